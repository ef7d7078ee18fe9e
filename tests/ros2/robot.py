"""A ROS 2 robot on Zenoh without ROS: PyPI's eclipse-zenoh publishes Odometry and JointState
that PyPI's rosbags serialises (its CDR serializer, its RIHS01 hashes for rmw_zenoh's keys),
in either key layout, and reads the server's DiagnosticArray back with rosbags.

    python robot.py CONFIG.json      (the configuration is described in robot_config below)

Prints one JSON object: what it published, and the diagnostics it received.
"""

import json
import math
import os
import random
import sys
import threading
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
ODOM, JOINT, DIAG = (
    "nav_msgs/msg/Odometry",
    "sensor_msgs/msg/JointState",
    "diagnostic_msgs/msg/DiagnosticArray",
)


def dds(name):
    package, _, message = name.split("/")
    return f"{package}::msg::dds_::{message}_"


def key(robot, topic, type_name):
    """The key a publisher puts `topic` (relative to the robot's namespace) on."""
    path = (robot["namespace"].strip("/") + "/" + topic).strip("/")
    if robot["layout"] == "rmw_zenoh":
        return f"{robot['domain']}/{path}/{dds(type_name)}/{TS.hash_rihs01(type_name)}"
    return path


def stamp(ns):
    return T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(ns):
    return T["std_msgs/msg/Header"](stamp=stamp(ns), frame_id="odom")


def odometry(ns, x, y, theta, w):
    vec = T["geometry_msgs/msg/Vector3"]
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2)
        ),
    )
    twist = T["geometry_msgs/msg/Twist"](linear=vec(x=0.0, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=w))
    m = T[ODOM](
        header=header(ns),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
    )
    return bytes(TS.serialize_cdr(m, ODOM))


def joint_state(ns, names, tau, order):
    """Efforts in the driver's order: `order[i]` is the actuator (0-3) of entry i."""
    m = T[JOINT](
        header=header(ns),
        name=[names[k] for k in order],
        position=np.zeros(4),
        velocity=np.zeros(4),
        effort=np.array([tau[k] for k in order], dtype=np.float64),
    )
    return bytes(TS.serialize_cdr(m, JOINT))


def attachment(seq, gid):
    """rmw_zenoh's: sequence number, source time (i64 little-endian), 16-byte gid."""
    return seq.to_bytes(8, "little", signed=True) + time.time_ns().to_bytes(8, "little") + gid


class Diagnostics:
    """Every DiagnosticArray of each robot, deserialised by rosbags."""

    def __init__(self, session, robots):
        self.lock = threading.Lock()
        self.seen = {r["namespace"]: {"arrays": 0, "first_level": {}, "last": []} for r in robots}
        self.subscribers = []
        for r in robots:
            k = key(r, "diagnostics", DIAG)
            self.subscribers.append(
                session.declare_subscriber(k, lambda s, ns=r["namespace"]: self.take(ns, s))
            )

    def take(self, ns, sample):
        started = time.monotonic()
        try:
            a = TS.deserialize_cdr(bytes(sample.payload.to_bytes()), DIAG)
        except Exception as e:  # noqa: BLE001 - a bad array is a finding, reported
            with self.lock:
                self.seen[ns].setdefault("undecodable", []).append(str(e))
            return
        statuses = [
            {
                "name": s.name,
                "level": int(s.level),
                "message": s.message,
                "hardware_id": s.hardware_id,
                "values": {v.key: v.value for v in s.values},
            }
            for s in a.status
        ]
        with self.lock:
            d = self.seen[ns]
            d["arrays"] += 1
            d["last"] = statuses
            d["key"] = str(sample.key_expr)
            for s in statuses:
                d["first_level"].setdefault(f"{s['name']}={s['level']}", started - T0)


T0 = time.monotonic()


def main():
    cfg = json.load(open(sys.argv[1]))
    rng = random.Random(cfg.get("seed", 1))
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    if cfg.get("connect"):
        conf.insert_json5("connect/endpoints", json.dumps(cfg["connect"]))
    if cfg.get("listen"):
        conf.insert_json5("listen/endpoints", json.dumps(cfg["listen"]))
    session = zenoh.open(conf)
    robots = cfg["robots"]
    diagnostics = Diagnostics(session, robots)
    if cfg.get("ready_file"):
        open(cfg["ready_file"], "w").write("ready\n")
    # Starts when told to (a file appears), or after a second for the subscribers to meet it.
    if cfg.get("go_file"):
        while not os.path.exists(cfg["go_file"]):
            time.sleep(0.05)
    else:
        time.sleep(cfg.get("settle", 1.0))
    block = zenoh.CongestionControl.BLOCK
    pubs = []
    for r in robots:
        pubs.append(
            (
                session.declare_publisher(key(r, "odom", ODOM), congestion_control=block),
                session.declare_publisher(key(r, "joint_states", JOINT), congestion_control=block),
            )
        )
    rows = [json.loads(line) for line in open(cfg["samples"])]
    rows = [r for r in rows if r[0] <= cfg["until"]]
    base_ns = time.time_ns() // 1_000_000 * 1_000_000
    gid = bytes(rng.getrandbits(8) for _ in range(16))
    names = cfg["joints"]
    order = cfg["driver_order"]
    counts = {"pairs": 0, "duplicates": 0, "malformed": 0, "wrong_type": 0, "joint_first": 0}
    seq = 0
    start = time.monotonic()
    for i, row in enumerate(rows):
        t, x, y, theta, w = row[:5]
        tau = row[5:9]
        ns = base_ns + round(t * 1e9)
        due = start + t / cfg["speed"]
        while (lag := due - time.monotonic()) > 0:
            time.sleep(lag)
        o, j = odometry(ns, x, y, theta, w), joint_state(ns, names, tau, order)
        for r, (po, pj) in zip(robots, pubs):
            msgs = [(po, o), (pj, j)]
            if rng.random() < 0.5:
                msgs.reverse()
                counts["joint_first"] += 1
            if rng.random() < cfg.get("duplicates", 0.0):
                msgs.append(msgs[0])
                counts["duplicates"] += 1
            for p, payload in msgs:
                seq += 1
                if r["layout"] == "rmw_zenoh":
                    p.put(payload, attachment=attachment(seq, gid))
                else:
                    p.put(payload)
        counts["pairs"] += 1
        if cfg.get("bad") and i == len(rows) // 3:
            for r, (po, pj) in zip(robots, pubs):
                po.put(b"\x00\x01\x00\x00not an odometry")
                pj.put(b"\xff\xff")
                # Well-formed, but naming none of the wheels.
                pj.put(joint_state(ns, ["a", "b", "c", "d"], tau, order))
                counts["malformed"] += 3
                if r["layout"] == "rmw_zenoh":
                    wrong = key(r, "odom", "std_msgs/msg/String")
                    session.put(wrong, bytes(TS.serialize_cdr(T["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String")))
                    counts["wrong_type"] += 1
    deadline = time.monotonic() + cfg.get("linger", 3.0)
    while time.monotonic() < deadline:
        time.sleep(0.1)
    with diagnostics.lock:
        seen = json.loads(json.dumps(diagnostics.seen))
    out = {
        "base_ns": base_ns,
        "published": counts,
        "wall": time.monotonic() - start,
        "diagnostic_keys": {r["namespace"]: key(r, "diagnostics", DIAG) for r in robots},
        "diagnostics": seen,
    }
    print(json.dumps(out))
    session.close()


if __name__ == "__main__":
    main()
