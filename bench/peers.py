#!/usr/bin/env python3
"""Peer timings for BENCHMARKS.md, on this machine: OpenCV's minMaxLoc on the same 640x480
frame emtrack's detector is timed on, OpenCV's threshold + connectedComponentsWithStats on the
20-spot frame emtrack's candidate search is timed on, and filterpy's KalmanFilter (7 states, 6 measurement rows,
the paper's pseudo-linear form) predict + update.

    python3 bench/peers.py [--json FILE] [--emtrack BENCH_JSON]

Re-executes itself in its own venv (target/peers-venv, created on first use with
opencv-python-headless, filterpy and numpy from PyPI). With --emtrack (the JSON of
`emtrack bench --json`) it prints both tables side by side with their ratios.
"""

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV = ROOT / "target" / "peers-venv"
PACKAGES = ["numpy", "opencv-python-headless", "filterpy"]


def in_venv() -> bool:
    return Path(sys.prefix).resolve() == VENV.resolve()


def ensure_venv() -> None:
    """Creates the venv on first use and re-runs this script inside it."""
    python = VENV / "bin" / "python"
    if not python.exists():
        print(f"creating {VENV} with {' '.join(PACKAGES)}", file=sys.stderr)
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
        subprocess.run(
            [str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", *PACKAGES],
            check=True,
        )
    os.execv(str(python), [str(python), __file__, *sys.argv[1:]])


def benchmark_frame(width: int, height: int):
    """The frame of `emtrack_detect::benchmark_frame`: the same xorshift noise and spot."""
    return benchmark_image(width, height, [(401.3, 233.7, 150.0)])


def benchmark_scene(width: int, height: int, count: int):
    """The frame of `emtrack_detect::benchmark_scene`: the same noise, `count` spots on a grid."""
    import math

    columns = max(1, math.ceil(math.sqrt(count)))
    rows = max(1, -(-count // columns))
    spots = []
    for i in range(count):
        c, r = i % columns, i // columns
        spots.append(
            (
                (c + 0.5) * width / columns + 0.3,
                (r + 0.5) * height / rows + 0.6,
                40.0 + 190.0 * i / (max(count, 2) - 1),
            )
        )
    return benchmark_image(width, height, spots)


def benchmark_image(width: int, height: int, spots):
    """Uniform xorshift noise of 10-14 gray with Gaussian spots (u, v, amplitude), sigma 1.2 px."""
    import numpy as np

    state = 0x2545F4914F6CDD1D
    mask = (1 << 64) - 1
    noise = np.empty(width * height, dtype=np.uint8)
    for i in range(width * height):
        state ^= (state << 13) & mask
        state ^= state >> 7
        state ^= (state << 17) & mask
        noise[i] = state % 5
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    light = np.zeros((height, width))
    for u, v, a in spots:
        light += a * np.exp(-((x - u) ** 2 + (y - v) ** 2) / 2.88)
    frame = np.minimum(10.0 + light + noise.reshape(height, width), 255.0)
    return frame.astype(np.uint8)


def per_call_ns(fn, budget_s: float) -> float:
    """Median over batches of ~2 ms of the time per call, ns."""
    n = 1
    while True:
        t = time.perf_counter_ns()
        for _ in range(n):
            fn()
        if time.perf_counter_ns() - t > 500_000:
            break
        n *= 2
    batch = max(1, int(n * 4))
    samples = []
    end = time.perf_counter() + budget_s
    while time.perf_counter() < end or len(samples) < 5:
        t = time.perf_counter_ns()
        for _ in range(batch):
            fn()
        samples.append((time.perf_counter_ns() - t) / batch)
    return statistics.median(samples)


def time_min_max_loc(budget_s: float) -> dict:
    import cv2

    frame = benchmark_frame(640, 480)
    _, peak, _, loc = cv2.minMaxLoc(frame)
    cv2.setNumThreads(1)
    ns = per_call_ns(lambda: cv2.minMaxLoc(frame), budget_s)
    return {"ns_per_frame": ns, "peak": peak, "argmax": list(loc), "opencv": cv2.__version__}


def time_connected_components(budget_s: float) -> dict:
    """OpenCV's threshold + connectedComponentsWithStats (8-connected) on emtrack's candidate
    frame, at emtrack's threshold: the grid background's median + 12 gray (the detector's
    min_peak_above_background, which the noise's 6 sigma does not exceed here)."""
    import cv2
    import numpy as np

    frame = benchmark_scene(640, 480, 20)
    level = float(np.median(frame[::8, ::8])) + 12.0
    cv2.setNumThreads(1)

    def search():
        _, binary = cv2.threshold(frame, level, 255, cv2.THRESH_BINARY)
        return cv2.connectedComponentsWithStats(binary, connectivity=8)

    count = search()[0] - 1  # label 0 is the background
    ns = per_call_ns(search, budget_s)
    return {"ns_per_frame": ns, "components": int(count), "threshold": level, "opencv": cv2.__version__}


def time_filterpy(budget_s: float) -> dict:
    """filterpy's linear KF on emtrack's benchmark track: state [p, v, c], dt = 20 ms, the
    paper's 6-row pseudo-linear measurement (H changes per frame in emtrack; fixed here, which
    only flatters filterpy)."""
    import filterpy
    import numpy as np
    from filterpy.kalman import KalmanFilter

    dt = 0.02
    kf = KalmanFilter(dim_x=7, dim_z=6)
    kf.x = np.array([0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    kf.P = np.eye(7) * 1e-4
    kf.P[6, 6] = 1e-5
    f = np.eye(7)
    f[0:3, 3:6] = np.eye(3) * dt
    kf.F = f
    kf.Q = np.eye(7) * 1e-6
    b = np.array([0.004, 1.0, -0.003])
    b /= np.linalg.norm(b)
    proj = np.eye(3) - np.outer(b, b)
    h = np.zeros((6, 7))
    h[0:3, 0:3] = proj
    h[3:6, 0:3] = np.eye(3)
    h[3:6, 6] = -5.0 * b
    kf.H = h
    kf.R = np.eye(6) * 1e-6
    z = h @ kf.x + 1e-4

    def step():
        kf.predict()
        kf.update(z)

    ns = per_call_ns(step, budget_s)
    return {"ns_per_update": ns, "filterpy": filterpy.__version__, "numpy": np.__version__}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", help="write the peer figures here")
    parser.add_argument("--emtrack", help="JSON of `emtrack bench --json` to compare with")
    parser.add_argument("--seconds", type=float, default=3.0, help="time budget per figure")
    args = parser.parse_args()
    if not in_venv():
        ensure_venv()
    peers = {
        "machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine()},
        "opencv_minmaxloc": time_min_max_loc(args.seconds),
        "opencv_components": time_connected_components(args.seconds),
        "filterpy_kf_7x6": time_filterpy(args.seconds),
    }
    cv = peers["opencv_minmaxloc"]["ns_per_frame"]
    fp = peers["filterpy_kf_7x6"]["ns_per_update"]
    print(f"OpenCV {peers['opencv_minmaxloc']['opencv']} minMaxLoc 640x480   {cv / 1e3:8.2f} µs per frame")
    cc = peers["opencv_components"]
    print(f"OpenCV threshold + connectedComponentsWithStats 640x480, 20 spots   {cc['ns_per_frame'] / 1e3:8.2f} µs per frame ({cc['components']} components)")
    print(f"filterpy {peers['filterpy_kf_7x6']['filterpy']} KalmanFilter 7x6 predict+update   {fp / 1e3:8.2f} µs")
    if args.emtrack:
        ours = json.loads(Path(args.emtrack).read_text())
        det = ours["detector"]["ns_per_frame"]
        filt = ours["filter"]["ns_per_update"]
        print(f"emtrack full detection {det / 1e3:.2f} µs = {det / cv:.2f} x minMaxLoc (which only finds the maximum)")
        print(f"emtrack default filter {filt:.0f} ns: filterpy takes {fp / filt:.0f} x as long")
        peers["ratios"] = {"detector_over_minmaxloc": det / cv, "filterpy_over_default_filter": fp / filt}
        if "candidates" in ours:
            cand = ours["candidates"]["ns_per_frame"]
            print(f"emtrack candidate search {cand / 1e3:.2f} µs = {cand / cc['ns_per_frame']:.2f} x OpenCV's threshold + components (which measures no photometry)")
            peers["ratios"]["candidates_over_opencv_components"] = cand / cc["ns_per_frame"]
    if args.json:
        Path(args.json).write_text(json.dumps(peers, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
