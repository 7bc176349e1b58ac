#!/usr/bin/env python3
"""Attacks a vehicle's public Zenoh endpoint as a stranger would, with two plain eclipse-zenoh
clients, and prints what got through as one JSON line.

Client A subscribes to the vehicle's JSON estimates. Client B, connected to the same endpoint
with no credentials, then tries to write into what A reads:
  1. declares a publisher on A's key and puts `--puts` estimates with a made-up position;
  2. deletes that key;
  3. declares a liveliness token among the vehicle's process tokens;
  4. declares a queryable on the estimate key that answers with the made-up position.
A counts the real estimates and the spoofed ones, lists the liveliness tokens, and sends a get
on the estimate key. On a read-only endpoint nothing of B's reaches A while the real estimates
keep flowing. Exit status 0 either way: the caller judges the figures.
"""

import argparse
import json
import threading
import time

import zenoh

from zenoh_peer import client

MADE_UP = [123.0, -456.0, 789.0]


def is_spoof(payload: bytes) -> bool:
    try:
        return json.loads(payload).get("position") == MADE_UP
    except (ValueError, AttributeError):
        return False


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--connect", required=True)
    parser.add_argument("--vehicle", required=True)
    parser.add_argument("--puts", type=int, default=20)
    parser.add_argument("--seconds", type=float, default=3.0)
    args = parser.parse_args()
    key = f"emtrack/{args.vehicle}/target0/estimate"
    counts = {"real": 0, "spoofed": 0, "deletes": 0}
    lock = threading.Lock()

    def on_sample(sample):
        with lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                counts["deletes"] += 1
            elif is_spoof(sample.payload.to_bytes()):
                counts["spoofed"] += 1
            else:
                counts["real"] += 1

    a, b = client(args.connect), client(args.connect)
    subscriber = a.declare_subscriber(key, on_sample)
    # The real estimates reach A before B starts (50 Hz: a second is plenty).
    deadline = time.monotonic() + 10.0
    while counts["real"] == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    spoof = json.dumps({"position": MADE_UP, "status": "tracking", "has_state": True})
    publisher = b.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_JSON)
    for _ in range(args.puts):
        publisher.put(spoof)
        time.sleep(0.01)
    b.delete(key)
    token = b.liveliness().declare_token(f"emtrack/{args.vehicle}/alive/intruder")

    def answer(query):
        query.reply(key, spoof)

    queryable = b.declare_queryable(key, answer)
    time.sleep(args.seconds)
    tokens = [str(r.ok.key_expr) for r in a.liveliness().get(f"emtrack/{args.vehicle}/alive/**") if r.ok]
    replies = [r.ok.payload.to_bytes() for r in a.get(key) if r.ok]
    with lock:
        result = dict(counts)
    result["tokens"] = sorted(tokens)
    result["replies"] = len(replies)
    result["spoofed_replies"] = sum(is_spoof(r) for r in replies)
    for x in (queryable, token, publisher, subscriber):
        x.undeclare()
    a.close()
    b.close()
    print(json.dumps(result))


if __name__ == "__main__":
    main()
