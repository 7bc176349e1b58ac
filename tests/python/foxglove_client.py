#!/usr/bin/env python3
"""A Foxglove WebSocket client (subprotocol `foxglove.sdk.v1`, the current name of the
protocol first published as `foxglove.websocket.v1`: the same messages; spoken with the
`websockets` package, decoded with `foxglove-schemas-protobuf`) against `emtrack view`, with an
eclipse-zenoh client beside it on the vehicle's JSON estimates as the reference.

It waits (bounded) for the view to advertise the topics of `--vehicle`, subscribes to them,
collects `--seconds` of message data, and prints one JSON line: the server info, the advertised
channels, message counts per topic, how many scene updates and track points agree with the
JSON estimate of the same stamp (and how many disagree), whether each track point's error is
the JSON estimate minus the JSON truth of its stamp and lies within its ±3σ band, and the
brightest pixel of the last image patch. Exit status 0 either way: the caller judges the figures.
"""

import argparse
import asyncio
import json
import struct
import time

import websockets
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from zenoh_peer import client as zenoh_client

SUBPROTOCOL = "foxglove.sdk.v1"
LEGACY_SUBPROTOCOL = "foxglove.websocket.v1"
MESSAGE_DATA = 0x01


def stamp_ns(t):
    return t.seconds * 1_000_000_000 + t.nanos


async def watch(args, reference, truths):
    v, target, sensor = args.vehicle, args.target, args.sensor
    wanted = {
        f"/{v}/{target}/scene": "scene",
        f"/{v}/{target}/track": "track",
        f"/{v}/{sensor}/pose": "pose",
        f"/{v}/{sensor}/patch": "patch",
        "/tf": "tf",
    }
    out = {
        "server_info": None,
        "channels": {},
        "counts": {name: 0 for name in wanted.values()},
        "scene_matched": 0,
        "scene_mismatched": 0,
        "track_matched": 0,
        "track_mismatched": 0,
        "unreferenced": 0,
        "error_matched": 0,
        "error_mismatched": 0,
        "within_three_sigma": 0,
        "truth_entities": 0,
        "mismatches": [],
        "patch": None,
        "tf": None,
    }
    async with websockets.connect(
        args.url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=10
    ) as ws:
        out["subprotocol"] = ws.subprotocol
        by_subscription = {}
        deadline = time.monotonic() + args.wait
        # The handshake: server info, then advertisements, until every wanted topic is there.
        while len(by_subscription) < len(wanted) and time.monotonic() < deadline:
            try:
                msg = await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic()))
            except asyncio.TimeoutError:
                break
            if isinstance(msg, bytes):
                continue
            m = json.loads(msg)
            if m.get("op") == "serverInfo":
                out["server_info"] = m
            elif m.get("op") == "advertise":
                subs = []
                for c in m["channels"]:
                    out["channels"][c["topic"]] = {
                        "encoding": c["encoding"],
                        "schemaName": c["schemaName"],
                        "schemaEncoding": c.get("schemaEncoding"),
                    }
                    if c["topic"] in wanted and c["topic"] not in by_subscription.values():
                        sid = len(by_subscription) + 1
                        by_subscription[sid] = c["topic"]
                        subs.append({"id": sid, "channelId": c["id"]})
                if subs:
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        out["subscribed"] = sorted(by_subscription.values())
        seen = []
        errors = []
        end = time.monotonic() + args.seconds
        while time.monotonic() < end:
            try:
                msg = await asyncio.wait_for(ws.recv(), max(0.05, end - time.monotonic()))
            except asyncio.TimeoutError:
                break
            if not isinstance(msg, bytes) or msg[0] != MESSAGE_DATA:
                continue
            sid, log_time = struct.unpack_from("<IQ", msg, 1)
            payload = msg[13:]
            name = wanted.get(by_subscription.get(sid))
            if name is None:
                continue
            out["counts"][name] += 1
            if name == "scene":
                update = SceneUpdate.FromString(payload)
                for e in update.entities:
                    out["truth_entities"] += e.id == "truth"
                    if e.id != "estimate" or not e.spheres:
                        continue
                    p = e.spheres[0].pose.position
                    seen.append(("scene", stamp_ns(e.timestamp), [p.x, p.y, p.z], None))
            elif name == "track":
                t = json.loads(payload)
                if t["has_state"]:
                    seen.append(("track", t["stamp_ns"], t["position"], t["nis"]))
                    errors.append(t)
            elif name == "patch":
                img = RawImage.FromString(payload)
                values = list(img.data) if img.encoding == "mono8" else [
                    v for (v,) in struct.iter_unpack("<H", img.data)
                ]
                brightest = max(range(len(values)), key=values.__getitem__)
                out["patch"] = {
                    "width": img.width,
                    "height": img.height,
                    "encoding": img.encoding,
                    "step": img.step,
                    "frame_id": img.frame_id,
                    "brightest": [brightest % img.width, brightest // img.width],
                    "max": max(values),
                    "min": min(values),
                    "log_time_is_stamp": log_time == stamp_ns(img.timestamp),
                }
            elif name == "tf":
                tf = FrameTransform.FromString(payload)
                out["tf"] = {"parent": tf.parent_frame_id, "child": tf.child_frame_id}
    # Judged after the window, so the reference's own delivery has caught up.
    await asyncio.sleep(0.5)
    for what, stamp, position, nis in seen:
        judge(out, what, reference, stamp, position, nis)
    for t in errors:
        ref, truth = reference.get(t["stamp_ns"]), truths.get(t["stamp_ns"])
        if ref is None or truth is None or t["error_m"] is None:
            continue
        expected = [ref["position"][i] - truth[i] for i in range(3)]
        out["error_matched" if t["error_m"] == expected else "error_mismatched"] += 1
        out["within_three_sigma"] += all(
            abs(t["error_m"][i]) <= t["three_sigma_m"][i] for i in range(3)
        )
        ratios = [abs(t["error_m"][i]) / t["three_sigma_m"][i] for i in range(3)]
        out["worst_error_to_three_sigma"] = [
            max(w, r) for w, r in zip(out.get("worst_error_to_three_sigma", [0, 0, 0]), ratios)
        ]
        out["last_error_norm_m"] = t["error_norm_m"]
    return out


async def legacy_handshake(url):
    """The HTTP status a client offering only the protocol's old name gets (None: accepted)."""
    try:
        async with websockets.connect(url, subprotocols=[LEGACY_SUBPROTOCOL], open_timeout=10):
            return None
    except websockets.exceptions.InvalidStatus as e:
        return e.response.status_code


def judge(out, what, reference, stamp, position, nis):
    """Counts a message as agreeing with the JSON estimate of its stamp, or not."""
    ref = reference.get(stamp)
    if ref is None:
        out["unreferenced"] += 1
        return
    same = ref["position"] == position and (nis is None or ref["nis"] == nis)
    out[f"{what}_{'matched' if same else 'mismatched'}"] += 1
    if not same and len(out["mismatches"]) < 3:
        out["mismatches"].append({"what": what, "stamp": stamp, "got": position, "json": ref})


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--connect", required=True, help="the vehicle's public Zenoh endpoint")
    ap.add_argument("--vehicle", required=True)
    ap.add_argument("--target", default="target0")
    ap.add_argument("--sensor", default="cam0")
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--wait", type=float, default=15.0)
    args = ap.parse_args()
    reference = {}
    truths = {}

    def on_truth(sample):
        t = json.loads(bytes(sample.payload.to_bytes()))
        truths[t["stamp_ns"]] = t["emitter_position"]

    def on_estimate(sample):
        e = json.loads(bytes(sample.payload.to_bytes()))
        reference[e["stamp_ns"]] = {"position": e["position"], "nis": e["nis"]}

    session = zenoh_client(args.connect)
    sub = session.declare_subscriber(
        f"emtrack/{args.vehicle}/{args.target}/estimate", on_estimate
    )
    truth_sub = session.declare_subscriber(
        f"emtrack/{args.vehicle}/{args.sensor}/truth", on_truth
    )
    try:
        out = asyncio.run(watch(args, reference, truths))
        out["legacy_name_status"] = asyncio.run(legacy_handshake(args.url))
    finally:
        sub.undeclare()
        truth_sub.undeclare()
        session.close()
    out["reference_estimates"] = len(reference)
    out["reference_truths"] = len(truths)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
