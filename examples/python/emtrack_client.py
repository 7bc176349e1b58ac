#!/usr/bin/env python3
"""A ground-station client for emtrack, using only eclipse-zenoh (pip install eclipse-zenoh==1.10.2).

It connects to a vehicle's Zenoh endpoint as a read-only client (no credentials), then
  1. subscribes to the JSON estimates `emtrack/<vehicle>/<target>/estimate` and prints them,
  2. lists the liveliness tokens under `emtrack/**` (one per running pipeline process),
  3. sends a get on `emtrack/**` (latest estimate, health, running config) and prints the replies.

It exits with status 0 when every check passes, so it doubles as a test of the remote interface:
    python3 examples/python/emtrack_client.py --connect tcp/127.0.0.1:7447 --seconds 5 --min-rate 40

JSON or bincode: every estimate is published twice, as JSON on `.../estimate` and as the fixed
526-byte little-endian layout of docs/messages.md on `.../estimate/bincode`. Each sample carries
its format in Zenoh's Encoding (`application/json`, or `application/octet-stream` with the
schema `emtrack.Estimate.v1`), so a client picks one by the key it subscribes to and can check
the encoding before it decodes.
"""

import argparse
import json
import signal
import struct
import sys
import threading
import time

import zenoh


def parse_args():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447", help="vehicle endpoint")
    parser.add_argument("--key", default="emtrack/*/*/estimate", help="estimate key expression")
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to count estimates")
    parser.add_argument(
        "--wait", type=float, default=30.0, help="how long to wait for the first estimate"
    )
    parser.add_argument(
        "--min-rate", type=float, default=0.0, help="fail below this many estimates per second"
    )
    parser.add_argument("--quiet", action="store_true", help="print only the summary")
    return parser.parse_args()


# The bincode estimate: fixed-width little-endian fields in declaration order (docs/messages.md).
ESTIMATE_BINCODE = struct.Struct("<I QQQQ I BB 3d 3d d d 49d d I d I I")
TRACK_STATES = ("lost", "initializing", "tracking", "coasting")


def decode_bincode_estimate(data):
    """Decodes the 526-byte bincode estimate into the same field names as the JSON one."""
    if len(data) != ESTIMATE_BINCODE.size:
        raise ValueError(f"{len(data)} bytes, expected {ESTIMATE_BINCODE.size}")
    f = ESTIMATE_BINCODE.unpack(data)
    return {
        "version": f[0],
        "seq": f[1],
        "stamp_ns": f[2],
        "publish_ns": f[3],
        "measurement_seq": f[4],
        "status": TRACK_STATES[f[5]],
        "has_state": bool(f[6]),
        "observable": bool(f[7]),
        "position": list(f[8:11]),
        "velocity": list(f[11:14]),
        "sqrt_power": f[14],
        "power": f[15],
        "covariance": [list(f[16 + 7 * i : 23 + 7 * i]) for i in range(7)],
        "nis": f[65],
        "nis_dof": f[66],
        "observability": f[67],
    }


def client_config(endpoint, wait_s):
    # A client (not a peer) with multicast scouting off: it talks to the one endpoint given, and
    # keeps trying for `wait_s` while the vehicle comes up.
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("client"))
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("connect/timeout_ms", json.dumps(int(wait_s * 1000)))
    config.insert_json5("connect/retry", json.dumps({"period_init_ms": 100, "period_max_ms": 500}))
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


class EstimateCounter:
    """Counts and checks estimates as they arrive on Zenoh's callback thread."""

    def __init__(self, quiet):
        self.quiet = quiet
        self.lock = threading.Lock()
        self.count = 0
        self.bad = []
        self.first = None
        self.last = None
        self.started = threading.Event()
        self.by_seq = {}

    def __call__(self, sample):
        now = time.monotonic()
        try:
            if not str(sample.encoding).startswith("application/json"):
                raise ValueError(f"encoding {sample.encoding}")
            estimate = json.loads(sample.payload.to_bytes())
            position = estimate["position"]
            if len(position) != 3 or not all(isinstance(v, (int, float)) for v in position):
                raise ValueError(f"position {position!r} is not a 3-vector")
            for field in ("stamp_ns", "velocity", "covariance", "power", "status", "nis"):
                if field not in estimate:
                    raise ValueError(f"missing field {field}")
        except (ValueError, KeyError, TypeError) as error:
            with self.lock:
                self.bad.append(f"{sample.key_expr}: {error}")
            return
        with self.lock:
            self.by_seq[estimate["seq"]] = estimate
            self.count += 1
            self.first = self.first if self.first is not None else now
            self.last = now
        self.started.set()
        if not self.quiet:
            x, y, z = position
            print(
                f"{sample.key_expr}  seq {estimate['seq']:6d}  {estimate['status']:12s}"
                f"  position ({x:8.3f}, {y:8.3f}, {z:8.3f}) m  power {estimate['power']:.3f}"
            )


def compare_encodings(json_by_seq, binary_samples):
    """Decodes every bincode sample and compares it with the JSON estimate of the same seq."""
    compared = 0
    for data in binary_samples:
        try:
            decoded = decode_bincode_estimate(data)
        except (ValueError, IndexError, struct.error) as error:
            return [f"bincode estimate does not decode: {error}"]
        reference = json_by_seq.get(decoded["seq"])
        if reference is None:
            continue
        for field, value in decoded.items():
            if reference[field] != value:
                return [f"seq {decoded['seq']}: bincode {field} = {value}, JSON {reference[field]}"]
        compared += 1
    print(f"bincode: {len(binary_samples)} estimates, {compared} identical to their JSON twin")
    return [] if compared else ["no bincode estimate matched a JSON one"]


def main():
    args = parse_args()
    # Like any command-line tool, end quietly when the reader of stdout goes (`| head`).
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    zenoh.init_log_from_env_or("error")
    failures = []
    with zenoh.open(client_config(args.connect, args.wait)) as session:
        counter = EstimateCounter(args.quiet)
        subscriber = session.declare_subscriber(args.key, counter)
        # The same estimates in bincode, to check that both encodings say the same thing.
        binary = {}
        binary_subscriber = session.declare_subscriber(
            args.key + "/bincode",
            lambda sample: binary.update([(len(binary), sample.payload.to_bytes())]),
        )
        # The vehicle may still be starting: the rate is counted from the first estimate on.
        if not counter.started.wait(args.wait):
            print(f"FAIL: no estimate on {args.key} within {args.wait} s", file=sys.stderr)
            return 1
        time.sleep(args.seconds)
        subscriber.undeclare()
        binary_subscriber.undeclare()
        failures += compare_encodings(counter.by_seq, list(binary.values()))
        with counter.lock:
            count, elapsed = counter.count, counter.last - counter.first
        rate = (count - 1) / elapsed if elapsed > 0 else 0.0
        print(f"estimates: {count} in {elapsed:.1f} s = {rate:.1f} Hz on {args.key}")
        if counter.bad:
            failures.append(f"{len(counter.bad)} malformed estimates, first: {counter.bad[0]}")
        if rate < args.min_rate:
            failures.append(f"estimate rate {rate:.1f} Hz is below {args.min_rate} Hz")

        tokens = []
        for reply in session.liveliness().get("emtrack/**", timeout=2.0):
            if reply.ok is not None:
                tokens.append(str(reply.ok.key_expr))
        print(f"liveliness tokens: {', '.join(sorted(tokens)) or 'none'}")
        if not tokens:
            failures.append("no liveliness token under emtrack/**")

        replies = 0
        for reply in session.get("emtrack/**", timeout=2.0):
            if reply.ok is not None:
                replies += 1
                body = reply.ok.payload.to_bytes()
                print(f"get reply: {reply.ok.key_expr} ({len(body)} bytes, {reply.ok.encoding})")
            else:
                print(f"get error: {reply.err.payload.to_string()}")
        if replies == 0:
            failures.append("no reply to a get on emtrack/**")

    for failure in failures:
        print(f"FAIL: {failure}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
