#!/usr/bin/env python3
"""A fake PX4 or ArduPilot autopilot on PyPI's pymavlink, for emtrack's vehicle process.

An independent MAVLink peer: nothing here comes from emtrack's code. It speaks to the vehicle
process the way an autopilot on a companion computer's UDP port does, and checks what it is
sent:

- a kinematic multirotor that flies the velocity (and heading) of the SET_POSITION_TARGET_LOCAL_NED
  setpoints it receives through a first-order velocity loop, and hovers when they stop for
  `offboard_timeout_s` (PX4's COM_OF_LOSS_T failsafe);
- a 1 Hz HEARTBEAT (MAV_TYPE_QUADROTOR, from system 1 component 1);
- the pose streams only once asked for with MAV_CMD_SET_MESSAGE_INTERVAL, at the asked
  interval: ODOMETRY (PX4 style) or ATTITUDE_QUATERNION + LOCAL_POSITION_NED (ArduPilot style);
- a boot clock `clock_ahead_s` ahead of CLOCK_MONOTONIC; TIMESYNC requests answered from it, each
  reply delayed by up to `timesync_jitter_ms` (so one sample alone is wrong by up to half that);
  TIMESYNC requests of its own at 1 Hz, whose answers tell it the vehicle's clock;
- checks of every setpoint: frame MAV_FRAME_LOCAL_NED, type mask 0x0DC7 (or 0x09C7, with a
  heading), target ids, rate; any command other than SET_MESSAGE_INTERVAL, any SET_MODE, arming
  or takeoff is recorded as forbidden;
- faults on request (`[faults]`): extra pose messages with NaN, a non-unit quaternion, an old
  time stamp, or from a foreign system id (`nan_every`, `nonunit_every`, `backwards_every`,
  `foreign_every`: one after every N-th regular pose message, between `from_s` and `until_s`
  after the start), and a window of heartbeat silence (`heartbeat_silence_s = [from, to]`).

Started by emtrack's launcher as a `[[process]]` with `ready = "started"`:
`python fake_autopilot.py --config FILE --name NAME`; FILE holds its table (see `Config`).
The airframe starts at its table's `start_enu`, facing `start_yaw_deg` (degrees
counter-clockwise from east). On SIGTERM/SIGINT it writes a JSON report to `report` (relative to
its working directory) and exits.
"""

import argparse
import json
import math
import os
import random
import select
import signal
import socket
import statistics
import sys
import time
import tomllib

from pymavlink.dialects.v20 import common as mavlink

VELOCITY_ONLY = 0x0DC7
VELOCITY_AND_YAW = 0x09C7
ALLOWED_MASKS = {VELOCITY_ONLY, VELOCITY_AND_YAW}


def monotonic_ns():
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def wrap(a):
    """An angle wrapped into (-pi, pi]."""
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi


class Multirotor:
    """NED kinematics: a first-order velocity loop with acceleration and speed limits."""

    def __init__(self, position_ned, yaw, cfg):
        self.p = list(position_ned)
        self.v = [0.0, 0.0, 0.0]
        self.yaw = yaw
        self.tau = cfg.get("velocity_tau_s", 0.4)
        self.max_accel = cfg.get("max_accel_mps2", 3.0)
        self.max_speed = cfg.get("max_speed_mps", 5.0)
        self.max_yaw_rate = math.radians(cfg.get("max_yaw_rate_dps", 60.0))

    def step(self, dt, velocity, yaw):
        speed = math.sqrt(sum(c * c for c in velocity))
        if speed > self.max_speed:
            velocity = [c * self.max_speed / speed for c in velocity]
        steps = max(1, math.ceil(dt / 0.005))
        h = dt / steps
        for _ in range(steps):
            a = [(t - c) / self.tau for t, c in zip(velocity, self.v)]
            norm = math.sqrt(sum(c * c for c in a))
            if norm > self.max_accel:
                a = [c * self.max_accel / norm for c in a]
            self.v = [c + ac * h for c, ac in zip(self.v, a)]
            self.p = [c + vc * h for c, vc in zip(self.p, self.v)]
        if yaw is not None:
            turn = wrap(yaw - self.yaw)
            limit = self.max_yaw_rate * dt
            self.yaw = wrap(self.yaw + max(-limit, min(limit, turn)))

    def quaternion(self):
        """q_NED<-FRD (w, x, y, z) of the level vehicle."""
        return [math.cos(self.yaw / 2), 0.0, 0.0, math.sin(self.yaw / 2)]


class Autopilot:
    def __init__(self, cfg):
        self.cfg = cfg
        self.style = cfg.get("style", "px4")
        if self.style not in ("px4", "ardupilot"):
            raise SystemExit(f"fake autopilot: style must be px4 or ardupilot, not {self.style!r}")
        self.ahead_ns = int(cfg.get("clock_ahead_s", 1000.0) * 1e9)
        self.jitter_ns = int(cfg.get("timesync_jitter_ms", 3.0) * 1e6)
        self.offboard_timeout_ns = int(cfg.get("offboard_timeout_s", 0.5) * 1e9)
        self.random = random.Random(cfg.get("seed", 1))
        faults = cfg.get("faults", {})
        self.faults = {k: int(faults.get(k, 0)) for k in ("nan_every", "nonunit_every", "backwards_every", "foreign_every")}
        # Pose faults are injected between these times after the start only, so that every one
        # is sent while the vehicle listens (not into its shutdown).
        self.fault_window = (faults.get("from_s", 0.0), faults.get("until_s", math.inf))
        self.silence = faults.get("heartbeat_silence_s")  # [from, to] after start, or None
        if "start_enu" not in cfg:
            raise SystemExit("fake autopilot: its config has no `start_enu` (where the airframe starts)")
        start_enu, start_yaw_deg = cfg["start_enu"], cfg.get("start_yaw_deg", 0.0)
        e, n, u = start_enu
        self.body = Multirotor([n, e, -u], wrap(math.pi / 2 - math.radians(start_yaw_deg)), cfg)
        self.target_velocity = [0.0, 0.0, 0.0]
        self.target_yaw = None

        scheme, host, port = cfg["connect"].split(":")
        if scheme != "udpout":
            raise SystemExit("fake autopilot: only `udpout:HOST:PORT` (it sends first, like PX4)")
        self.peer = (host, int(port))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.foreign = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)

        self.started_ns = monotonic_ns()
        self.streams = {}  # message id -> [interval ns, next due ns]
        self.pending = []  # (due ns, bytes): delayed TIMESYNC replies
        self.last_setpoint_ns = None
        self.in_failsafe = True
        self.own_timesync = {}  # ts1 -> sent ns
        self.report = {
            "style": self.style,
            "clock_ahead_ns": self.ahead_ns,
            "heartbeats_sent": 0,
            "pose_messages_sent": 0,
            "positions_sent": 0,
            "injected": {"nan": 0, "nonunit": 0, "backwards": 0, "foreign": 0},
            "interval_requests": {},
            "forbidden_commands": [],
            "setpoints": 0,
            "zero_setpoints": 0,
            "bad_mask": 0,
            "bad_frame": 0,
            "bad_target": 0,
            "masks": {},
            "setpoint_rate_hz_median": None,
            "max_setpoint_speed_mps": 0.0,
            "setpoints_during_silence": 0,
            "offboard_losses": 0,
            "vehicle_heartbeats": 0,
            "vehicle_heartbeat_types": [],
            "vehicle_clock_minus_monotonic_ns": None,
            "vehicle_timesync_rtt_ns": None,
            "timesync_requests_answered": 0,
            "track_enu": [],
            "final_enu": None,
        }
        self.setpoint_times = []
        self.own_offsets = []  # (round trip, vehicle - ours) of the vehicle's answers

    # -- time ---------------------------------------------------------------------------------
    def boot_ns(self, now):
        return now + self.ahead_ns

    def silent(self, now):
        if not self.silence:
            return False
        t = (now - self.started_ns) * 1e-9
        return self.silence[0] <= t < self.silence[1]

    # -- sending ------------------------------------------------------------------------------
    def send(self, msg, mav=None):
        data = msg.pack(mav or self.mav)
        try:
            self.sock.sendto(data, self.peer)
        except ConnectionRefusedError:
            pass  # the vehicle is not listening yet: an ICMP error for an earlier datagram

    def heartbeat(self, now):
        if self.silent(now):
            return
        autopilot = mavlink.MAV_AUTOPILOT_PX4 if self.style == "px4" else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, autopilot,
                                            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                                            0, mavlink.MAV_STATE_ACTIVE))
        self.report["heartbeats_sent"] += 1

    def fault_due(self, kind, count):
        every = self.faults[kind]
        t = (monotonic_ns() - self.started_ns) * 1e-9
        in_window = self.fault_window[0] <= t < self.fault_window[1]
        return in_window and every > 0 and count % every == every - 1

    def send_pose(self, msg_id, now):
        b = self.body
        boot = self.boot_ns(now)
        q = b.quaternion()
        n = self.report["pose_messages_sent"]
        self.report["pose_messages_sent"] += 1
        if msg_id == mavlink.MAVLINK_MSG_ID_ODOMETRY:
            def odometry(t_us, p, q, mav=None):
                self.send(self.mav.odometry_encode(
                    t_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                    p[0], p[1], p[2], q, b.v[0], b.v[1], b.v[2], 0, 0, 0,
                    [float("nan")] * 21, [float("nan")] * 21), mav)
            t_us = boot // 1000
            odometry(t_us, b.p, q)
            self.report["positions_sent"] += 1
            self.inject(n, lambda kind, bad_p, bad_q, dt_us, mav: odometry(t_us + dt_us, bad_p, bad_q, mav))
        elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            self.send(self.mav.attitude_quaternion_encode(boot // 1_000_000, *q, 0, 0, 0))
        elif msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            t_ms = boot // 1_000_000

            def position(t, p, mav=None):
                self.send(self.mav.local_position_ned_encode(t, p[0], p[1], p[2], *b.v), mav)

            position(t_ms, b.p)
            self.report["positions_sent"] += 1

            def bad(kind, bad_p, bad_q, dt_us, mav):
                if kind == "nonunit":  # a bad attitude: it must not replace the good one
                    self.send(self.mav.attitude_quaternion_encode(t_ms, *bad_q, 0, 0, 0), mav)
                else:
                    position(t_ms + dt_us // 1000, bad_p, mav)
            self.inject(n, bad)

    def inject(self, n, send_bad):
        """After regular pose message n, the faults due: extra messages that must not count."""
        b = self.body
        q = b.quaternion()
        if self.fault_due("nan_every", n):
            send_bad("nan", [float("nan"), b.p[1], b.p[2]], q, 0, None)
            self.report["injected"]["nan"] += 1
        if self.fault_due("nonunit_every", n):
            send_bad("nonunit", b.p, [c * 1.1 for c in q], 0, None)
            self.report["injected"]["nonunit"] += 1
        if self.fault_due("backwards_every", n):
            send_bad("backwards", b.p, q, -10_000, None)
            self.report["injected"]["backwards"] += 1
        if self.fault_due("foreign_every", n):
            send_bad("foreign", [c + 50.0 for c in b.p], q, 0, self.foreign)
            self.report["injected"]["foreign"] += 1

    # -- receiving ----------------------------------------------------------------------------
    def handle(self, msg, now):
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self.report["vehicle_heartbeats"] += 1
            if msg.type not in self.report["vehicle_heartbeat_types"]:
                self.report["vehicle_heartbeat_types"].append(msg.type)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                # Stamp now, answer later: the delay is in the return leg, as on a busy link.
                reply = self.mav.timesync_encode(self.boot_ns(now), msg.ts1)
                due = now + int(self.random.uniform(0, self.jitter_ns))
                self.pending.append((due, reply))
                self.report["timesync_requests_answered"] += 1
            elif msg.ts1 in self.own_timesync:
                sent = self.own_timesync.pop(msg.ts1)
                rtt = now - sent
                ours = (sent + now) // 2  # on CLOCK_MONOTONIC
                self.own_offsets.append((rtt, msg.tc1 - ours))
        elif kind == "COMMAND_LONG":
            if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                msg_id, interval_us = int(msg.param1), msg.param2
                known = {"px4": {331}, "ardupilot": {31, 32}}[self.style]
                ok = msg_id in known and interval_us > 0 and msg.target_system in (0, 1)
                if ok and msg_id in self.streams:
                    # A repeated request (the vehicle asks again whenever the heartbeat comes
                    # back) changes the interval, not the schedule: sending at once could repeat
                    # the last message's `time_boot_ms`.
                    self.streams[msg_id][0] = int(interval_us * 1000)
                elif ok:
                    self.streams[msg_id] = [int(interval_us * 1000), now]
                    self.report["interval_requests"][str(msg_id)] = interval_us
                result = mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_UNSUPPORTED
            else:
                self.report["forbidden_commands"].append(f"COMMAND_LONG {msg.command}")
                result = mavlink.MAV_RESULT_DENIED
            self.send(self.mav.command_ack_encode(msg.command, result))
        elif kind in ("COMMAND_INT", "SET_MODE"):
            self.report["forbidden_commands"].append(kind)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.setpoint(msg, now)

    def setpoint(self, msg, now):
        r = self.report
        r["setpoints"] += 1
        r["masks"][hex(msg.type_mask)] = r["masks"].get(hex(msg.type_mask), 0) + 1
        if msg.type_mask not in ALLOWED_MASKS:
            r["bad_mask"] += 1
            return
        if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            r["bad_frame"] += 1
            return
        if (msg.target_system, msg.target_component) != (1, 1):
            r["bad_target"] += 1
            return
        if self.silence and self.silent(now):
            # Past the vehicle's heartbeat timeout (plus a second) nothing may arrive.
            timeout = self.cfg.get("vehicle_heartbeat_timeout_s", 3.0)
            if (now - self.started_ns) * 1e-9 > self.silence[0] + timeout + 1.0:
                r["setpoints_during_silence"] += 1
        v = [msg.vx, msg.vy, msg.vz]
        speed = math.sqrt(sum(c * c for c in v))
        r["max_setpoint_speed_mps"] = max(r["max_setpoint_speed_mps"], speed)
        if speed == 0.0:
            r["zero_setpoints"] += 1
        self.target_velocity = v
        self.target_yaw = msg.yaw if msg.type_mask == VELOCITY_AND_YAW else None
        self.setpoint_times.append(now)
        self.last_setpoint_ns = now
        self.in_failsafe = False

    # -- the loop -----------------------------------------------------------------------------
    def run(self, stop):
        last_step = monotonic_ns()
        next_heartbeat = last_step
        next_timesync = last_step + 500_000_000
        next_track = last_step
        while not stop["now"]:
            now = monotonic_ns()
            # Physics, then the offboard-loss failsafe.
            if self.last_setpoint_ns is not None and not self.in_failsafe and now - self.last_setpoint_ns > self.offboard_timeout_ns:
                self.in_failsafe = True
                self.report["offboard_losses"] += 1
            velocity = [0.0, 0.0, 0.0] if self.in_failsafe else self.target_velocity
            self.body.step((now - last_step) * 1e-9, velocity, None if self.in_failsafe else self.target_yaw)
            last_step = now
            if now >= next_heartbeat:
                self.heartbeat(now)
                next_heartbeat += 1_000_000_000
            if now >= next_timesync:
                ts1 = now
                self.own_timesync[ts1] = now
                self.send(self.mav.timesync_encode(0, ts1))
                next_timesync += 1_000_000_000
            if now >= next_track:
                n, e, d = self.body.p
                self.report["track_enu"].append([now, e, n, -d])
                next_track += 100_000_000
            for msg_id in sorted(self.streams):
                interval, due = self.streams[msg_id]
                if now >= due:
                    self.send_pose(msg_id, now)
                    # No catch-up bursts after a late wake-up: two messages of one stream
                    # within a millisecond would share ArduPilot's `time_boot_ms` (the second
                    # is then rightly refused as not after the first), which a real autopilot
                    # never sends.
                    self.streams[msg_id][1] = max(due + interval, now + interval // 2)
            for item in [p for p in self.pending if p[0] <= now]:
                self.pending.remove(item)
                self.send(item[1])
            deadlines = [next_heartbeat, next_timesync, next_track] + [d for _, d in self.streams.values()] + [d for d, _ in self.pending]
            if not self.in_failsafe:
                deadlines.append(self.last_setpoint_ns + self.offboard_timeout_ns + 1)
            wait = max(0.0, (min(deadlines) - monotonic_ns()) * 1e-9)
            try:
                ready, _, _ = select.select([self.sock], [], [], wait)
            except InterruptedError:
                continue
            if ready:
                try:
                    data = self.sock.recv(65536)
                except (BlockingIOError, ConnectionRefusedError):
                    continue
                received = monotonic_ns()
                try:
                    messages = self.mav.parse_buffer(data) or []
                except mavlink.MAVError:
                    continue
                for msg in messages:
                    self.handle(msg, received)

    def write_report(self, path):
        r = self.report
        times = self.setpoint_times
        if len(times) > 10:
            gaps = [b - a for a, b in zip(times, times[1:]) if b - a < 200_000_000]
            if gaps:
                r["setpoint_rate_hz_median"] = 1e9 / statistics.median(gaps)
        if self.own_offsets:
            # The vehicle's answer with the lowest round trip: vehicle clock - ours.
            # Both clocks are this machine's CLOCK_MONOTONIC, so a correct answer gives ~0.
            rtt, offset = min(self.own_offsets)
            r["vehicle_clock_minus_monotonic_ns"] = offset
            r["vehicle_timesync_rtt_ns"] = rtt
        n, e, d = self.body.p
        r["final_enu"] = [e, n, -d]
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(r, f)
        os.replace(tmp, path)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True)
    parser.add_argument("--name", default="autopilot")
    args = parser.parse_args()
    with open(args.config, "rb") as f:
        cfg = tomllib.load(f)
    autopilot = Autopilot(cfg)
    stop = {"now": False}

    def on_signal(*_):
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    print(f"fake {autopilot.style} autopilot sending to {autopilot.peer}", file=sys.stderr, flush=True)
    autopilot.run(stop)
    autopilot.write_report(cfg.get("report", "autopilot-report.json"))


if __name__ == "__main__":
    main()
