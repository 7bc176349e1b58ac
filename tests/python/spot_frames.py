"""Raw gray frames of one Gaussian spot on a known path, written to stdout at a steady rate: a
camera for the pipe source (`source = "pipe"`) that needs nothing but Python's standard library.

The scene is config/pipe-demo.toml's (which draws it with ffmpeg): a spot of σ 1.5 px, 180 gray
levels above a background of 12 (8 bits; ×257 for 16 bits), 320×240, centred at

    u(t) = 159.5 + 80 cos(0.8 t),  v(t) = 119.5 + 60 sin(0.8 t),  t = frame / fps,

each pixel rounded to the nearest gray level, frames paced like ffmpeg's `-re` (frame n is
written at start + n / fps). Stops at `--frames` or when the reader goes away.

    python3 spot_frames.py [--format gray|gray16le] [--fps 25] [--frames N]
"""

import argparse
import math
import sys
import time

WIDTH, HEIGHT = 320, 240
BACKGROUND, AMPLITUDE, TWO_SIGMA_SQUARED = 12.0, 180.0, 4.5
# Beyond this radius the spot adds less than half a gray level: the background as it is.
RADIUS = 6


def centre(t):
    return 159.5 + 80.0 * math.cos(0.8 * t), 119.5 + 60.0 * math.sin(0.8 * t)


def frame(n, fps, scale, background_frame, bytes_per_pixel):
    """Frame `n` as bytes: the background, with the spot's neighbourhood drawn over it."""
    pixels = bytearray(background_frame)
    u, v = centre(n / fps)
    for y in range(max(0, int(v) - RADIUS), min(HEIGHT, int(v) + RADIUS + 2)):
        for x in range(max(0, int(u) - RADIUS), min(WIDTH, int(u) + RADIUS + 2)):
            r2 = (x - u) ** 2 + (y - v) ** 2
            level = round(scale * (BACKGROUND + AMPLITUDE * math.exp(-r2 / TWO_SIGMA_SQUARED)))
            at = (y * WIDTH + x) * bytes_per_pixel
            pixels[at : at + bytes_per_pixel] = level.to_bytes(bytes_per_pixel, "little")
    return bytes(pixels)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--format", choices=["gray", "gray16le"], default="gray")
    parser.add_argument("--fps", type=float, default=25.0)
    parser.add_argument("--frames", type=int, default=0, help="0: until the reader goes away")
    args = parser.parse_args()
    bytes_per_pixel = 1 if args.format == "gray" else 2
    # 16 bits: the same scene at full scale (3084 + 46260 e^…, ffmpeg's gray16le of pipe-demo).
    scale = 1.0 if bytes_per_pixel == 1 else 257.0
    background_frame = round(scale * BACKGROUND).to_bytes(bytes_per_pixel, "little") * (
        WIDTH * HEIGHT
    )
    out = sys.stdout.buffer
    start = time.monotonic()
    n = 0
    try:
        while args.frames == 0 or n < args.frames:
            due = start + n / args.fps
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            out.write(frame(n, args.fps, scale, background_frame, bytes_per_pixel))
            out.flush()
            n += 1
    except (BrokenPipeError, KeyboardInterrupt):
        pass


if __name__ == "__main__":
    main()
