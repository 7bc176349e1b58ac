#!/usr/bin/env python3
"""Reads an emtrack recording with PyPI's `mcap` reader (and `mcap-protobuf-support` with
`foxglove-schemas-protobuf` for the Foxglove channels), independently of the Rust writer, and
prints what it found as one JSON object:

  complete      the file has its summary and footer (a clean stop)
  stopped       why streaming stopped early (a truncated file: a killed recorder), or null
  channels      topic -> schema name, schema encoding, message encoding, messages read
  summary       topic -> the message count the file's own statistics claim (complete files)
  image         the first foxglove.RawImage: size, encoding, step, bytes, and whether its
                pixels equal those of the native frame of the same stamp
  scene         the last foxglove.SceneUpdate's entity ids, and the estimate entity's position
                beside the native estimate of the same stamp
  nis           dof -> updates and mean NIS of the native estimates that tested a residual

Native messages are decoded with `struct` from the layouts of docs/messages.md.

    read_mcap.py FILE [--stream]

--stream reads record by record (mcap's NonSeekingReader), as a reader must for a file without
its footer; it stops at the first incomplete record.
"""

import argparse
import json
import struct
import sys

from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory

FRAME_HEADER = struct.Struct("<IIQQIIIIQ")  # 48 bytes
ESTIMATE = struct.Struct("<IIQQQ3d3dd49dddIIIIQQ")  # 528 bytes
assert FRAME_HEADER.size == 48 and ESTIMATE.size == 528


def stamp_ns(t):
    return t.seconds * 1_000_000_000 + t.nanos


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("file")
    ap.add_argument("--stream", action="store_true")
    args = ap.parse_args()
    decoder = DecoderFactory()
    decoders = {}
    out = {"complete": False, "stopped": None, "channels": {}, "summary": {}}
    frames = {}  # stamp -> pixels
    estimates = {}  # stamp -> position
    nis = {}  # dof -> [updates, sum of NIS]
    first_image = None
    last_scene = None
    with open(args.file, "rb") as f:
        if args.stream:
            messages = NonSeekingReader(f).iter_messages(log_time_order=False)
        else:
            reader = make_reader(f)
            summary = reader.get_summary()
            out["complete"] = summary is not None
            if summary is not None and summary.statistics is not None:
                for c in summary.channels.values():
                    out["summary"][c.topic] = summary.statistics.channel_message_counts.get(c.id, 0)
            messages = reader.iter_messages(log_time_order=False)
        try:
            for schema, channel, message in messages:
                entry = out["channels"].setdefault(
                    channel.topic,
                    {
                        "schema": schema.name if schema else None,
                        "schema_encoding": schema.encoding if schema else None,
                        "message_encoding": channel.message_encoding,
                        "count": 0,
                    },
                )
                entry["count"] += 1
                name = schema.name if schema else ""
                if name.startswith("emtrack.Frame."):
                    h = FRAME_HEADER.unpack_from(message.data)
                    frames[h[3]] = bytes(message.data[48:])
                elif name.startswith("emtrack.Estimate."):
                    e = ESTIMATE.unpack_from(message.data)
                    estimates[e[3]] = list(e[5:8])
                    value, dof = e[61], e[63]
                    if dof > 0 and value == value:  # tested a residual, finite NIS
                        n = nis.setdefault(str(dof), [0, 0.0])
                        n[0] += 1
                        n[1] += value
                elif schema is not None and schema.encoding == "protobuf":
                    if schema.id not in decoders:
                        decoders[schema.id] = decoder.decoder_for(channel.message_encoding, schema)
                    decoded = decoders[schema.id](message.data)
                    if name == "foxglove.RawImage" and first_image is None:
                        first_image = decoded
                    elif name == "foxglove.SceneUpdate":
                        last_scene = decoded
        except Exception as e:  # a truncated file ends in an incomplete record
            out["stopped"] = f"{type(e).__name__}: {e}"
    if first_image is not None:
        stamp = stamp_ns(first_image.timestamp)
        out["image"] = {
            "width": first_image.width,
            "height": first_image.height,
            "encoding": first_image.encoding,
            "step": first_image.step,
            "bytes": len(first_image.data),
            "frame_id": first_image.frame_id,
            "stamp_ns": stamp,
            "matches_native_frame": frames.get(stamp) == bytes(first_image.data),
        }
    if last_scene is not None:
        scene = {"entities": [e.id for e in last_scene.entities]}
        for e in last_scene.entities:
            if e.id == "estimate" and e.spheres:
                p = e.spheres[0].pose.position
                scene["estimate_position"] = [p.x, p.y, p.z]
                scene["native_position"] = estimates.get(stamp_ns(e.timestamp))
        out["scene"] = scene
    out["nis"] = {dof: {"updates": n, "mean": total / n} for dof, (n, total) in nis.items()}
    json.dump(out, sys.stdout)
    print()


if __name__ == "__main__":
    main()
