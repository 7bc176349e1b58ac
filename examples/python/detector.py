#!/usr/bin/env python3
"""A complete emtrack front end in Python: the detector, with nothing of emtrack's code.

It follows `docs/messages.md` ("Writing another front end") step by step and needs only the PyPI
packages `iceoryx2==0.10.0` and `numpy`. In a run config it replaces `emtrack-detector`:

    [[process]]
    name = "detector"
    executable = "examples/python/detector.py"   # a path: relative to the run config's directory
    [process.config]
    sensor = "cam0"
    camera_info = "camera.yaml"

For every frame on `<ns>/<sensor>/frame` it publishes exactly one `Measurement` on
`<ns>/<sensor>/measurement`: the brightest pixel, the intensity-weighted centroid of the window
around it, the background-subtracted flux as the strength (with its sigma from the background
noise and the shot noise), and the bearing through a pinhole camera model read from the ROS
`camera_info` file (plumb_bob distortion undone by fixed-point iteration). The photometry is
the one `docs/messages.md` describes for `emtrack-detector`, written again in numpy. It counts its own work on its counter
board and publishes its status once a second, as the launcher requires.

With a `[candidates]` table it also publishes, for every frame, a `CandidateList` on
`<ns>/<sensor>/candidates` (docs/messages.md): the form a multi-target tracker reads. This
front end finds one spot per frame, so its lists hold that one spot (its shape, `area` and
`moments`, left 0: not measured here); a front end that finds several lists them all, brightest
first.

Run `python3 examples/python/detector.py --help` for the options; `emtrack run` passes
`--config FILE --name NAME`.
"""

import argparse
import ctypes
import math
import os
import sys
import time
import tomllib

import iceoryx2 as iox2
import numpy as np

VERSION = 3  # emtrack_msgs::VERSION
MONO8 = 1
# FrameHeader.exposure_us of a camera whose exposure is not fixed: its strengths are not power.
EXPOSURE_AUTO = 0xFFFFFFFF

# Measurement flags and reject reasons (docs/messages.md).
DETECTED, STRENGTH_VALID, SATURATED, FRAME_REJECTED = 1, 2, 4, 8
WRONG_SIZE, UNKNOWN_FORMAT, WRONG_VERSION, STAMP_BACKWARDS = 1, 2, 3, 4
# Process states of a Status.
READY, DEGRADED, STOPPED = 1, 2, 3


class FrameHeader(ctypes.Structure):
    """`emtrack::FrameHeader`, 48 bytes: the user header of a frame."""

    _fields_ = [
        ("version", ctypes.c_uint32),
        ("pixel_format", ctypes.c_uint32),
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("stride", ctypes.c_uint32),
        ("exposure_us", ctypes.c_uint32),
        ("publish_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name the Rust side uses."""
        return "emtrack::FrameHeader"


class Measurement(ctypes.Structure):
    """`emtrack::Measurement`, 136 bytes."""

    _fields_ = [
        ("version", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("seq", ctypes.c_uint64),
        ("frame_seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("bearing", ctypes.c_double * 3),
        ("pixel", ctypes.c_double * 2),
        ("strength", ctypes.c_double),
        ("strength_sigma", ctypes.c_double),
        ("peak", ctypes.c_double),
        ("flux", ctypes.c_double),
        ("background", ctypes.c_double),
        ("saturated_pixels", ctypes.c_uint32),
        ("reject_reason", ctypes.c_uint32),
        ("frames_missed_before", ctypes.c_uint64),
        ("frame_publish_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name the Rust side uses."""
        return "emtrack::Measurement"


CANDIDATES = 64  # emtrack_msgs::candidates::CAPACITY
# CandidateList flags: the frame was refused.
LIST_FRAME_REJECTED = 1


class CandidateSpot(ctypes.Structure):
    """`emtrack::CandidateSpot`, 120 bytes: one spot of a `CandidateList`."""

    _fields_ = [
        ("bearing", ctypes.c_double * 3),
        ("pixel", ctypes.c_double * 2),
        ("strength", ctypes.c_double),
        ("strength_sigma", ctypes.c_double),
        ("peak", ctypes.c_double),
        ("flux", ctypes.c_double),
        ("background", ctypes.c_double),
        ("moments", ctypes.c_double * 3),
        ("area", ctypes.c_uint32),
        ("saturated_pixels", ctypes.c_uint32),
        # The measurement's DETECTED, STRENGTH_VALID and SATURATED bits, at the same places.
        ("flags", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]


class CandidateList(ctypes.Structure):
    """`emtrack::CandidateList`, 7752 bytes: every candidate spot of one frame."""

    _fields_ = [
        ("version", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("seq", ctypes.c_uint64),
        ("frame_seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("frame_publish_ns", ctypes.c_uint64),
        ("reject_reason", ctypes.c_uint32),
        ("count", ctypes.c_uint32),
        ("beyond_capacity", ctypes.c_uint32),
        ("masked_pixels", ctypes.c_uint32),
        ("background", ctypes.c_double),
        ("background_sigma", ctypes.c_double),
        ("spots", CandidateSpot * CANDIDATES),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name the Rust side uses."""
        return "emtrack::CandidateList"


def candidate_list(m: Measurement, seq: int) -> CandidateList:
    """The list of frame `m` answers: its one spot when it has one, none when it has none,
    and the reason when the frame was refused."""
    out = CandidateList(version=VERSION, seq=seq, frame_seq=m.frame_seq, stamp_ns=m.stamp_ns)
    out.frame_publish_ns = m.frame_publish_ns
    if m.flags & FRAME_REJECTED:
        out.flags = LIST_FRAME_REJECTED
        out.reject_reason = m.reject_reason
        return out
    out.background = m.background
    if m.flags & DETECTED:
        spot = out.spots[0]
        spot.bearing[:] = m.bearing[:]
        spot.pixel[:] = m.pixel[:]
        spot.strength, spot.strength_sigma = m.strength, m.strength_sigma
        spot.peak, spot.flux, spot.background = m.peak, m.flux, m.background
        spot.saturated_pixels = m.saturated_pixels
        spot.flags = m.flags & (DETECTED | STRENGTH_VALID | SATURATED)
        out.count = 1
    return out


class Counter(ctypes.Structure):
    """`emtrack::Counter`, 32 bytes: a named counter."""

    _fields_ = [("name", ctypes.c_char * 24), ("value", ctypes.c_uint64)]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name the Rust side uses."""
        return "emtrack::Counter"


class Status(ctypes.Structure):
    """`emtrack::Status`, 824 bytes."""

    _fields_ = [
        ("version", ctypes.c_uint32),
        ("state", ctypes.c_uint32),
        ("stamp_ns", ctypes.c_uint64),
        ("pid", ctypes.c_uint32),
        ("counter_count", ctypes.c_uint32),
        ("name", ctypes.c_char * 32),
        ("counters", Counter * 24),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name the Rust side uses."""
        return "emtrack::Status"


class CounterBoardHeader(ctypes.Structure):
    """`emtrack::CounterBoardHeader`, 24 bytes: the header entry of a counter board."""

    _fields_ = [
        ("version", ctypes.c_uint32),
        ("pid", ctypes.c_uint32),
        ("counter_count", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("updated_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name the Rust side uses."""
        return "emtrack::CounterBoardHeader"


# Checklist items 3 and 4: the QoS every emtrack process uses (docs/messages.md, "Services").
FRAME_QOS = {"publishers": 1, "subscribers": 2, "buffer": 5, "history": 0}
STREAM_QOS = {"publishers": 2, "subscribers": 6, "buffer": 512, "history": 0}
LATEST_QOS = {"publishers": 2, "subscribers": 4, "buffer": 8, "history": 1}
EVENT_PORTS = 8  # notifiers and listeners of every paired event service
BOARD_SLOTS = 32
BOARD_HEADER_KEY = 0xFFFFFFFF


def monotonic_ns() -> int:
    """CLOCK_MONOTONIC, the clock of every stamp on the vehicle."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


class Camera:
    """A pinhole camera with plumb_bob distortion from a ROS camera_info YAML file."""

    def __init__(self, path: str):
        text = open(path, encoding="utf-8").read()
        self.width = int(_yaml_scalar(text, "image_width"))
        self.height = int(_yaml_scalar(text, "image_height"))
        k = _yaml_data(text, "camera_matrix")
        d = _yaml_data(text, "distortion_coefficients")
        model = _yaml_scalar(text, "distortion_model").strip("\"'")
        if model not in ("plumb_bob", "rational_polynomial") or len(k) != 9:
            raise ValueError(f"{path}: this detector reads plumb_bob pinhole cameras, not {model}")
        self.fx, self.cx, self.fy, self.cy = k[0], k[2], k[4], k[5]
        self.d = (d + [0.0] * 5)[:5]

    def bearing(self, u: float, v: float):
        """The unit bearing (optical frame) of pixel (u, v), or None where distortion folds."""
        xd, yd = (u - self.cx) / self.fx, (v - self.cy) / self.fy
        k1, k2, p1, p2, k3 = self.d
        x, y = xd, yd
        for _ in range(20):
            r2 = x * x + y * y
            radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
            dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            nx, ny = (xd - dx) / radial, (yd - dy) / radial
            if abs(nx - x) < 1e-12 and abs(ny - y) < 1e-12:
                break
            x, y = nx, ny
        if not (math.isfinite(x) and math.isfinite(y)):
            return None
        n = math.sqrt(x * x + y * y + 1.0)
        return (x / n, y / n, 1.0 / n)


def _yaml_scalar(text: str, key: str) -> str:
    for line in text.splitlines():
        if line.strip().startswith(key + ":"):
            return line.split(":", 1)[1].strip()
    raise KeyError(f"camera_info: no `{key}`")


def _yaml_data(text: str, key: str) -> list:
    at = text.index(key + ":")
    start = text.index("[", text.index("data", at))
    return [float(v) for v in text[start + 1 : text.index("]", start)].split(",") if v.strip()]


class Detector:
    """The per-frame work: one measurement per frame, every frame counted."""

    def __init__(self, camera: Camera, config: dict, from_zero: bool):
        self.camera = camera
        # Started before the camera (the first incarnation): its frames from 0 on were ours.
        self.from_zero = from_zero
        self.radius = int(config.get("window_radius", 5))
        self.min_above = float(config.get("min_peak_above_background", 12.0))
        self.min_sigmas = float(config.get("min_peak_sigmas", 6.0))
        self.gain = float(config.get("gain_e_per_gray", 4.0))
        self.saturation = int(config.get("saturation_level", 255))
        self.min_snr = float(config.get("min_strength_snr", 10.0))
        self.last_seq = None
        self.last_stamp = 0
        # What this detector counts of its own work: the launcher reconciles the run from it.
        self.counts = {
            "frames": 0,
            "measurements": 0,
            "measurements_unread": 0,
            "detections": 0,
            "rejected": 0,
            "dropped": 0,
            "next_frame_seq": 0,
        }

    def measure(self, h: FrameHeader, pixels: np.ndarray) -> Measurement:
        """The measurement answering frame `h` (counted as received and published)."""
        c = self.counts
        c["frames"] += 1
        c["next_frame_seq"] = h.seq + 1
        # Checklist item 6: a gap in the camera's numbering is frames this detector lost; a seq
        # going back is a restarted camera counting from 0 again, whose frames before it were
        # lost too (this detector was listening).
        if self.last_seq is None:
            missed = h.seq if self.from_zero else 0
        elif h.seq > self.last_seq:
            missed = h.seq - self.last_seq - 1
        elif h.seq < self.last_seq:
            missed = h.seq
        else:
            missed = 0
        c["dropped"] += missed
        m = Measurement(version=VERSION, seq=c["measurements"], frame_seq=h.seq, stamp_ns=h.stamp_ns)
        m.frames_missed_before = missed
        m.frame_publish_ns = h.publish_ns
        c["measurements"] += 1
        reason = self.check(h, pixels.size)
        self.last_seq = h.seq
        if reason:
            c["rejected"] += 1
            m.flags = FRAME_REJECTED
            m.reject_reason = reason
            return m
        self.last_stamp = h.stamp_ns
        img = np.lib.stride_tricks.as_strided(
            pixels, shape=(h.height, h.width), strides=(h.stride, 1)
        )
        at = int(np.argmax(img))
        vy, vx = divmod(at, h.width)
        peak = int(img[vy, vx])
        r = self.radius
        y0, y1 = max(vy - r, 0), min(vy + r + 1, h.height)
        x0, x1 = max(vx - r, 0), min(vx + r + 1, h.width)
        window = img[y0:y1, x0:x1].astype(np.float64)
        # Background: the median of the window's border ring; its spread: 1.4826 × the median
        # absolute deviation (at least 0.5 gray), robust to the spot's own tail.
        border = np.concatenate([window[0], window[-1], window[1:-1, 0], window[1:-1, -1]])
        background = float(np.median(border))
        sigma = max(1.4826 * float(np.median(np.abs(border - background))), 0.5)
        above = window - background
        # The strength: the whole window above the background, negative pixels included (so
        # the noise averages out instead of biasing the flux up).
        flux = float(above.sum())
        m.peak, m.background, m.flux = float(peak), background, flux
        m.saturated_pixels = int((window >= self.saturation).sum())
        if m.saturated_pixels:
            m.flags |= SATURATED
        peak_above = peak - background
        if peak_above < self.min_above or peak_above < self.min_sigmas * sigma:
            return m
        # The centroid of the pixels clearly above the background (3 sigma), weighted by how far.
        weights = np.where(window > background + 3.0 * sigma, above, 0.0)
        total = float(weights.sum())
        ys, xs = np.mgrid[y0:y1, x0:x1]
        u, v = (
            (float((weights * xs).sum()) / total, float((weights * ys).sum()) / total)
            if total > 0
            else (float(vx), float(vy))
        )
        bearing = self.camera.bearing(u, v)
        if bearing is None:
            return m
        m.flags |= DETECTED
        c["detections"] += 1
        m.bearing[:] = bearing
        m.pixel[:] = (u, v)
        # Checklist item 9: the strength in gray levels with its own sigma (the window's
        # background noise plus the flux's shot noise): the estimator weighs it by that sigma.
        m.strength = flux
        m.strength_sigma = math.sqrt(window.size * sigma**2 + max(flux, 0.0) / self.gain)
        fixed_exposure = h.exposure_us != EXPOSURE_AUTO
        if (
            fixed_exposure
            and m.saturated_pixels == 0
            and flux > 0
            and flux >= self.min_snr * m.strength_sigma
        ):
            m.flags |= STRENGTH_VALID
        return m

    def check(self, h: FrameHeader, length: int) -> int:
        """Why frame `h` is refused (0: it is not)."""
        if h.version != VERSION:
            return WRONG_VERSION
        if h.pixel_format != MONO8:
            return UNKNOWN_FORMAT
        if (
            h.width != self.camera.width
            or h.height != self.camera.height
            or h.stride < h.width
            or h.height == 0
            or h.stride * (h.height - 1) + h.width > length
        ):
            return WRONG_SIZE
        if self.last_seq is not None and h.seq > self.last_seq and h.stamp_ns <= self.last_stamp:
            return STAMP_BACKWARDS
        return 0


class Board:
    """Checklist item 6: the counter board the launcher created for this incarnation."""

    def __init__(self, node, name: str):
        try:
            service = (
                node.service_builder(iox2.ServiceName.new(name))
                .blackboard_opener(ctypes.c_uint32)
                .open()
            )
        except iox2.BlackboardOpenError:
            self.writer = None
            return
        self.service = service
        self.writer = service.writer_builder().create()
        self.slots = [self.writer.entry(ctypes.c_uint32(k), Counter) for k in range(BOARD_SLOTS)]
        self.header = self.writer.entry(ctypes.c_uint32(BOARD_HEADER_KEY), CounterBoardHeader)
        self.written = {}
        self.write({})

    def write(self, counts: dict):
        """Writes the changed counters, then the header (pid, count, time)."""
        if self.writer is None:
            return
        for i, (name, value) in enumerate(counts.items()):
            if self.written.get(i) != (name, value):
                self.slots[i].update_with_copy(Counter(name=name.encode(), value=value))
                self.written[i] = (name, value)
        self.header.update_with_copy(
            CounterBoardHeader(
                version=VERSION,
                pid=os.getpid(),
                counter_count=len(counts),
                updated_ns=monotonic_ns(),
            )
        )


def pubsub(node, name: str, payload, qos: dict, header=None):
    """Checklist item 3: open *or create* a service with emtrack's QoS for it."""
    builder = node.service_builder(iox2.ServiceName.new(name)).publish_subscribe(payload)
    if header is not None:
        builder = builder.user_header(header)
    builder = (
        builder.max_publishers(qos["publishers"])
        .max_subscribers(qos["subscribers"])
        .subscriber_max_buffer_size(qos["buffer"])
        .history_size(qos["history"])
        .enable_safe_overflow(True)
    )
    if header is not None:
        builder = builder.subscriber_max_borrowed_samples(1)
    return builder.open_or_create()


def event(node, name: str):
    """Checklist item 4: the event service paired with a data service."""
    return (
        node.service_builder(iox2.ServiceName.new(name))
        .event()
        .max_notifiers(EVENT_PORTS)
        .max_listeners(EVENT_PORTS)
        .open_or_create()
    )


def main() -> int:
    parser = argparse.ArgumentParser(description="emtrack detector in Python (a front end)")
    parser.add_argument("--config", required=True, help="TOML config (emtrack run writes it)")
    parser.add_argument("--name", default="detector", help="process name (status service)")
    args = parser.parse_args()
    # Checklist item 1: the launcher appends `--config FILE --name NAME`.
    with open(args.config, "rb") as f:
        config = tomllib.load(f)
    # Checklist item 2: the iceoryx2 prefix and namespace arrive in the [bus] table.
    bus = config.get("bus", {})
    namespace = bus.get("namespace", "emtrack")
    iox_config = iox2.config.default()
    iox_config.global_cfg.prefix = iox2.FileName.new(bus.get("iceoryx2_prefix", "emtrack_"))
    sensor = config.get("sensor", "cam0")
    camera = Camera(config["camera_info"])
    restart = int(os.environ.get("EMTRACK_RESTART", "0"))
    detector = Detector(camera, config.get("detector", {}), from_zero=restart == 0)

    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    node = (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new(args.name))
        .config(iox_config)
        .signal_handling_mode(iox2.SignalHandlingMode.HandleTerminationRequests)
        .create(iox2.ServiceType.Ipc)
    )
    frame_name = f"{namespace}/{sensor}/frame"
    frames = pubsub(node, frame_name, iox2.Slice[ctypes.c_uint8], FRAME_QOS, FrameHeader)
    subscriber = frames.subscriber_builder().buffer_size(FRAME_QOS["buffer"]).create()
    listener = event(node, frame_name).listener_builder().create()
    measurement_name = f"{namespace}/{sensor}/measurement"
    publisher = pubsub(node, measurement_name, Measurement, STREAM_QOS).publisher_builder().create()
    notifier = event(node, measurement_name).notifier_builder().create()
    status_name = f"{namespace}/{args.name}/status"
    status_out = pubsub(node, status_name, Status, LATEST_QOS).publisher_builder().create()
    status_notifier = event(node, status_name).notifier_builder().create()
    board = Board(node, f"{namespace}/{args.name}/counters/{restart}")
    lists = None
    if "candidates" in config:
        candidates_name = f"{namespace}/{sensor}/candidates"
        lists = pubsub(node, candidates_name, CandidateList, STREAM_QOS).publisher_builder().create()
        lists_notifier = event(node, candidates_name).notifier_builder().create()
        detector.counts["candidate_lists"] = 0

    def counts() -> dict:
        return dict(detector.counts, restarted=int(restart > 0))

    def report(state: int):
        # Checklist item 7: a status at 1 Hz, with the process's own pid.
        board.write(counts())
        s = Status(version=VERSION, state=state, stamp_ns=monotonic_ns(), pid=os.getpid())
        s.name = args.name.encode()
        items = list(counts().items())[:24]
        s.counter_count = len(items)
        for i, (k, v) in enumerate(items):
            s.counters[i] = Counter(name=k.encode(), value=v)
        status_out.loan_uninit().write_payload(s).send()
        status_notifier.notify()

    def drain():
        """Every frame waiting, measured and answered."""
        while (sample := subscriber.receive()) is not None:
            h = sample.user_header().contents
            # The pixels in place in shared memory: a view, never a copy.
            pixels = np.frombuffer(sample.payload().as_memory_view(), dtype=np.uint8)
            m = detector.measure(h, pixels)
            del pixels
            sample.delete()
            # Counted before it is sent: a kill in between is a loss the launcher puts down
            # to the kill, never a measurement nobody counted.
            # The candidates before the measurement: a multi-target estimator woken by the
            # measurement finds its frame's list already there.
            if lists is not None:
                listed = candidate_list(m, detector.counts["candidate_lists"])
                detector.counts["candidate_lists"] += 1
                board.write(counts())
                lists.loan_uninit().write_payload(listed).send()
                lists_notifier.notify()
            board.write(counts())
            out = publisher.loan_uninit().write_payload(m)
            if out.send() == 0:
                detector.counts["measurements_unread"] += 1
            notifier.notify()

    waitset = iox2.WaitSetBuilder.new().create(iox2.ServiceType.Ipc)
    frame_guard = waitset.attach_notification(listener)
    tick_guard = waitset.attach_interval(iox2.Duration.from_secs(1))
    report(READY)
    while True:
        attachments, result = waitset.wait_and_process()
        if result in (iox2.WaitSetRunResult.TerminationRequest, iox2.WaitSetRunResult.StopRequest):
            break
        for attachment in attachments:
            if attachment.has_event_from(frame_guard):
                listener.try_wait()
                drain()
            elif attachment.has_event_from(tick_guard):
                report(READY)
    # The camera stops first: what it sent last is still in the queue.
    drain()
    report(STOPPED)
    return 0


if __name__ == "__main__":
    sys.exit(main())
