#!/usr/bin/env python3
"""A motion-capture system's ROS 2 pose stream without ROS: `geometry_msgs/msg/PoseStamped`
serialised by PyPI's `rosbags` (Jazzy definitions, its RIHS01 hash in the key), put on Zenoh in
rmw_zenoh's layout (the data key, the 33-byte attachment: sequence, source time, GID) by PyPI's
`eclipse-zenoh`, stamped with this computer's system clock as a ROS driver stamps it.

First a few samples emtrack must refuse (each kind --bad times): on a key with another type
hash, without the attachment, and with truncated CDR. Then the poses of --poses (CSV:
t_s,px,py,pz,qx,qy,qz,qw), each at its time after the start, as fast as listed.

Prints one JSON object: the counts sent of each kind.

    ros2_mocap.py --connect ENDPOINT --poses CSV [--topic /mocap/cam0/pose] [--domain 0]
                  [--frame-id world] [--bad 2]
"""

import argparse
import csv
import json
import struct
import sys
import time

from rosbags.typesys import Stores, get_typestore

import zenoh_peer

TYPE = "geometry_msgs/msg/PoseStamped"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--poses", required=True)
    ap.add_argument("--topic", default="/mocap/cam0/pose")
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--frame-id", default="world")
    ap.add_argument("--bad", type=int, default=2)
    args = ap.parse_args()

    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    key = f"{args.domain}/{args.topic.lstrip('/')}/geometry_msgs::msg::dds_::PoseStamped_/{store.hash_rihs01(TYPE)}"
    wrong = key.rsplit("/", 1)[0] + "/RIHS01_" + "0" * 64
    gid = bytes(range(16))
    with open(args.poses) as f:
        rows = [[float(v) for v in r] for r in csv.reader(f) if r and not r[0].startswith("#")]

    def cdr(row, stamp_ns):
        t, px, py, pz, qx, qy, qz, qw = row
        msg = T[TYPE](
            header=T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000),
                frame_id=args.frame_id,
            ),
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=px, y=py, z=pz),
                orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
            ),
        )
        return bytes(store.serialize_cdr(msg, TYPE))

    session = zenoh_peer.client(args.connect)
    pub = session.declare_publisher(key)
    wrong_pub = session.declare_publisher(wrong)
    # Bounded: the vehicle's subscription reaches this client within moments of connecting.
    deadline = time.monotonic() + 10.0
    while not (pub.matching_status.matching and wrong_pub.matching_status.matching):
        if time.monotonic() > deadline:
            print(json.dumps({"failed": "no subscriber matched within 10 s"}))
            sys.exit(1)
        time.sleep(0.01)

    sent = {"good": 0, "wrong_hash": 0, "no_attachment": 0, "bad_cdr": 0}
    seq = 0

    def attachment():
        nonlocal seq
        seq += 1
        return struct.pack("<qqB", seq, time.time_ns(), 16) + gid

    for _ in range(args.bad):
        wrong_pub.put(cdr(rows[0], time.time_ns()), attachment=attachment())
        sent["wrong_hash"] += 1
        pub.put(cdr(rows[0], time.time_ns()))
        sent["no_attachment"] += 1
        pub.put(cdr(rows[0], time.time_ns())[:30], attachment=attachment())
        sent["bad_cdr"] += 1

    start = time.monotonic()
    for row in rows:
        wait = start + row[0] - time.monotonic()
        if wait > 0:
            time.sleep(wait)  # pacing the stream as a 200 Hz mocap would
        pub.put(cdr(row, time.time_ns()), attachment=attachment())
        sent["good"] += 1
    session.close()
    print(json.dumps(sent))


if __name__ == "__main__":
    main()
