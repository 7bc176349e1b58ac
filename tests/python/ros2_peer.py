#!/usr/bin/env python3
"""A ROS 2 subscriber of emtrack without ROS: PyPI's `eclipse-zenoh` for the transport and
`rosbags` (its own pure-Python CDR decoder, Jazzy message definitions and RIHS01 type hash) for
everything else, checking what the gateway publishes against rmw_zenoh's design document
(docs/ros2.md):

  tokens       the liveliness tokens under @ros2_lv/<domain>/**: the node's and one per
               publisher, each split as rmw_zenoh splits it, its type hash equal to rosbags'
  topics       per topic: samples decoded with rosbags, attachment layout, sequence numbers
  matched      PoseWithCovarianceStamped samples equal to the JSON estimate of the same state
               (position, the 3x3 covariance block, frame and stamp mapped to ROS time)

Prints one JSON object and exits 1 with the reason when a check fails.

    ros2_peer.py --connect ENDPOINT --vehicle V [--domain 0] [--namespace /emtrack]
                 [--target target0] [--seconds 5]
"""

import argparse
import json
import struct
import sys
import threading
import time

from rosbags.typesys import Stores, get_typestore

import zenoh_peer

TYPES = {
    "pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "odom": "nav_msgs/msg/Odometry",
    "cmd_vel": "geometry_msgs/msg/TwistStamped",
    "diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "tf": "tf2_msgs/msg/TFMessage",
}


def fail(why, figures):
    figures["failed"] = why
    print(json.dumps(figures))
    sys.exit(1)


def dds_name(ros_type):
    package, kind, name = ros_type.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def parse_token(key):
    """rmw_zenoh's Entity::make: split at '/', no empty part, names demangled."""
    parts = str(key).split("/")
    if any(p == "" for p in parts):
        raise ValueError(f"empty part in {key}")
    if parts[0] != "@ros2_lv":
        raise ValueError(f"admin space of {key}")
    demangle = lambda s: s.replace("%", "/")
    entity = {
        "domain": int(parts[1]),
        "zid": parts[2],
        "nid": parts[3],
        "id": parts[4],
        "kind": parts[5],
        "enclave": demangle(parts[6]),
        "namespace": demangle(parts[7]),
        "node": demangle(parts[8]),
    }
    if entity["kind"] == "NN":
        if len(parts) != 9:
            raise ValueError(f"node token of {len(parts)} parts: {key}")
        return entity
    if len(parts) != 13:
        raise ValueError(f"entity token of {len(parts)} parts: {key}")
    qos = parts[12].split(":")
    if len(qos) != 6 or len(qos[2].split(",")) != 2 or len(qos[5].split(",")) != 3:
        raise ValueError(f"QoS {parts[12]}")
    entity.update(
        topic=demangle(parts[9]),
        type=demangle(parts[10]),
        hash=demangle(parts[11]),
        reliability=qos[0],
        depth=qos[2].split(",")[1],
    )
    return entity


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--vehicle", required=True, help="the gateway's Zenoh vehicle name")
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--namespace", default="/emtrack")
    ap.add_argument("--target", default="target0")
    ap.add_argument("--planner-vehicle", default="vehicle0")
    ap.add_argument("--sensor", default="cam0")
    ap.add_argument("--seconds", type=float, default=5.0)
    args = ap.parse_args()

    store = get_typestore(Stores.ROS2_JAZZY)
    ns = args.namespace.rstrip("/")
    topics = {
        "pose": f"{ns}/{args.target}/pose",
        "odom": f"{ns}/{args.target}/odom",
        "cmd_vel": f"{ns}/{args.planner_vehicle}/cmd_vel",
        "diagnostics": "/diagnostics",
        "tf": "/tf",
    }
    keys = {
        name: f"{args.domain}/{topics[name].lstrip('/')}/{dds_name(t)}/{store.hash_rihs01(t)}"
        for name, t in TYPES.items()
    }
    figures = {"keys": keys, "topics": {}, "tokens": {}}
    lock = threading.Lock()
    samples = {name: [] for name in TYPES}
    unexpected = []
    estimates = []
    sensor_poses = []

    def on_ros(sample):
        key = str(sample.key_expr)
        for name, k in keys.items():
            if key == k:
                attachment = sample.attachment
                with lock:
                    samples[name].append(
                        (
                            bytes(sample.payload.to_bytes()),
                            None if attachment is None else bytes(attachment.to_bytes()),
                            time.time_ns() - time.monotonic_ns(),
                        )
                    )
                return
        with lock:
            unexpected.append(key)

    def on_estimate(sample):
        with lock:
            estimates.append(json.loads(sample.payload.to_bytes()))

    def on_sensor_pose(sample):
        with lock:
            sensor_poses.append(json.loads(sample.payload.to_bytes()))

    session = zenoh_peer.client(args.connect)
    subs = [
        session.declare_subscriber(f"{args.domain}/**", on_ros),
        session.declare_subscriber(f"emtrack/{args.vehicle}/{args.target}/estimate", on_estimate),
        session.declare_subscriber(f"emtrack/{args.vehicle}/{args.sensor}/pose", on_sensor_pose),
    ]
    time.sleep(args.seconds)  # collecting: the callbacks run on Zenoh's threads
    for s in subs:
        s.undeclare()

    # Discovery: what `ros2 node list` / `ros2 topic list` would see.
    tokens = [parse_token(r.ok.key_expr) for r in session.liveliness().get(f"@ros2_lv/{args.domain}/**", timeout=5.0) if r.ok is not None]
    session.close()
    nodes = [t for t in tokens if t["kind"] == "NN"]
    publishers = {t["topic"]: t for t in tokens if t["kind"] == "MP"}
    figures["tokens"] = {"nodes": [f"{t['namespace']}/{t['node']}" for t in nodes], "publishers": sorted(publishers)}
    if len(nodes) != 1:
        fail(f"{len(nodes)} node tokens", figures)
    node = nodes[0]
    for name, t in TYPES.items():
        p = publishers.get(topics[name])
        if p is None:
            fail(f"no publisher token for {topics[name]}", figures)
        if p["type"] != dds_name(t) or p["hash"] != store.hash_rihs01(t):
            fail(f"{topics[name]}: token type {p['type']} {p['hash']}", figures)
        if (p["zid"], p["nid"], p["namespace"], p["node"]) != (node["zid"], node["nid"], node["namespace"], node["node"]):
            fail(f"{topics[name]}: publisher token not of the node", figures)
        if p["reliability"] != "2":
            fail(f"{topics[name]}: QoS reliability {p['reliability']!r}, expected best effort (2)", figures)

    # Samples: rosbags decodes each; the attachment is rmw_zenoh's 33 bytes.
    decoded = {}
    gids = {}
    for name, got in samples.items():
        msgs = []
        last_seq = 0
        for payload, attachment, offset in got:
            if attachment is None or len(attachment) != 33:
                fail(f"{name}: attachment {attachment!r}", figures)
            seq, source_ns, gid_len = struct.unpack_from("<qqB", attachment)
            gid = attachment[17:]
            if gid_len != 16:
                fail(f"{name}: GID length {gid_len}", figures)
            if seq <= last_seq:
                fail(f"{name}: sequence {seq} after {last_seq}", figures)
            last_seq = seq
            if abs(source_ns - time.time_ns()) > 60e9:
                fail(f"{name}: source time {source_ns} is not the system clock", figures)
            gids.setdefault(name, gid)
            if gids[name] != gid:
                fail(f"{name}: the GID changed", figures)
            msgs.append((store.deserialize_cdr(payload, TYPES[name]), offset))
        decoded[name] = msgs
        figures["topics"][name] = {"samples": len(msgs), "last_sequence": last_seq}
    if len(set(gids.values())) != len(gids):
        fail("two publishers share a GID", figures)
    for name in ("pose", "odom", "diagnostics", "tf"):
        if not decoded[name]:
            fail(f"no {name} samples", figures)
    if unexpected:
        fail(f"samples on unexpected keys: {sorted(set(unexpected))[:3]}", figures)

    # Each pose against the JSON estimate of the same state.
    by_position = {tuple(e["position"]): e for e in estimates if e["has_state"]}
    matched = 0
    worst_stamp_ms = 0.0
    for msg, offset in decoded["pose"]:
        p = msg.pose.pose.position
        e = by_position.get((p.x, p.y, p.z))
        if e is None:
            continue
        matched += 1
        if msg.header.frame_id != "map":
            fail(f"pose frame {msg.header.frame_id!r}", figures)
        q = msg.pose.pose.orientation
        if (q.x, q.y, q.z, q.w) != (0.0, 0.0, 0.0, 1.0):
            fail("orientation is not the identity", figures)
        c = msg.pose.covariance
        for r in range(3):
            for k in range(3):
                if c[6 * r + k] != e["covariance"][r][k]:
                    fail(f"covariance[{r}][{k}] {c[6 * r + k]} vs {e['covariance'][r][k]}", figures)
        if min(c[21], c[28], c[35]) < 1e3:
            fail("rotation variances do not say unknown", figures)
        ros_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        worst_stamp_ms = max(worst_stamp_ms, abs(ros_ns - e["stamp_ns"] - offset) / 1e6)
    figures["matched"] = matched
    figures["estimates"] = len(estimates)
    figures["worst_stamp_error_ms"] = worst_stamp_ms
    if matched < 0.8 * len(decoded["pose"]) or matched == 0:
        fail(f"{matched} of {len(decoded['pose'])} poses equal a JSON estimate", figures)
    if worst_stamp_ms > 50.0:
        fail(f"ROS stamps off the mapped monotonic stamp by {worst_stamp_ms} ms", figures)

    odom_matched = 0
    for msg, _ in decoded["odom"]:
        p = msg.pose.pose.position
        e = by_position.get((p.x, p.y, p.z))
        if e is None:
            continue
        v = msg.twist.twist.linear
        if [v.x, v.y, v.z] != e["velocity"] or msg.child_frame_id != args.target:
            fail("odometry twist or child frame differs from the estimate", figures)
        if msg.twist.covariance[0] != e["covariance"][3][3]:
            fail("odometry velocity covariance differs", figures)
        odom_matched += 1
    figures["odom_matched"] = odom_matched
    if odom_matched == 0:
        fail("no odometry matched an estimate", figures)

    # /tf: the camera's optical frame in map, against the JSON pose of the same stamp.
    by_pose_position = {tuple(p["position"]): p for p in sensor_poses}
    tf_matched = 0
    for msg, offset in decoded["tf"]:
        for t in msg.transforms:
            if t.header.frame_id != "map" or t.child_frame_id != f"{args.sensor}_optical_frame":
                fail(f"/tf frames {t.header.frame_id!r} -> {t.child_frame_id!r}", figures)
            v = t.transform.translation
            p = by_pose_position.get((v.x, v.y, v.z))
            if p is None:
                continue
            r = t.transform.rotation
            w, x, y, z = p["orientation_wxyz"]
            if (r.x, r.y, r.z, r.w) != (x, y, z, w):
                fail(f"/tf rotation {(r.x, r.y, r.z, r.w)} vs pose wxyz {p['orientation_wxyz']}", figures)
            ros_ns = t.header.stamp.sec * 1_000_000_000 + t.header.stamp.nanosec
            if abs(ros_ns - p["stamp_ns"] - offset) > 50e6:
                fail("/tf stamp is not the pose's", figures)
            tf_matched += 1
    figures["tf_matched"] = tf_matched
    if tf_matched == 0:
        fail("no /tf transform matched a JSON sensor pose", figures)

    diag = decoded["diagnostics"][-1][0]
    figures["diagnostics"] = {s.name: int(s.level) for s in diag.status}
    if not any(s.name == "emtrack: estimator" and s.level == 0 for s in diag.status):
        fail("the estimator is not OK in the diagnostics", figures)
    for msg, _ in decoded["cmd_vel"]:
        if msg.header.frame_id != "map":
            fail(f"cmd_vel frame {msg.header.frame_id!r}", figures)
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
