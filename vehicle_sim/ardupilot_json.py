"""Firmware in the loop: vehicle_sim as the physics of ArduPilot SITL's JSON backend.

`ardurover --model JSON:127.0.0.1` sends servo frames over UDP to port 9002 and waits for one
state line per frame (spec: ArduPilot's libraries/SITL/examples/JSON/readme.md):

    frame (little-endian): uint16 magic (18458: 16 channels, 29569: 32), uint16 frame_rate (Hz),
                           uint32 frame_count, uint16 pwm[16 or 32]
    reply: "\\n" + compact JSON + "\\n": timestamp (s), imu.gyro (body rad/s), imu.accel_body
           (body m/s^2, specific force: -9.81 on z at rest), position (NED m), attitude
           ([roll, pitch, yaw] rad), velocity (NED m/s)

The firmware's parser needs the compact form (`separators=(",", ":")`): a space after a colon
makes it miss every field. We answer the address each frame came from.

Lock-step on frame_count, exactly once per new frame: a repeat (the firmware resends after 1 s
without an answer) gets the last state again without stepping; a gap (frames lost) steps once by
the frame's dt and is counted; a count going backwards is a firmware reboot and resets the
vehicle and the clock. Malformed datagrams are counted by kind (bad_magic, truncated, wrong_size,
bad_frame_rate) and get no answer; nothing a peer sends can stop the server.

The world is the simulator's own (vehicle_sim.world): the REMUS dynamics, the ocean current and
the gyro of our sensor model (its bias and noise are in imu.gyro). The firmware simulates the
rest of its sensors (GPS, compass, baro) from this state, as SITL does for its own models. The
vehicle is planar at the surface (down = 0, level), where a boat firmware's GPS works. The
servo-to-actuator conventions are in auv_sil/sections/firmware_json.py.
"""

from __future__ import annotations

import collections
import logging
import math
import socket
import struct
import time
from dataclasses import dataclass
from typing import Any

from auv_sil.config import Config
from vehicle_sim.telemetry import pwm_fraction
from vehicle_sim.world import World

log = logging.getLogger("vehicle_sim.ardupilot_json")

MAGIC_16, MAGIC_32 = 18458, 29569
_HEADER = struct.Struct("<HHI")  # magic, frame_rate, frame_count
FRAME_SIZES = {MAGIC_16: _HEADER.size + 2 * 16, MAGIC_32: _HEADER.size + 2 * 32}
GRAVITY = 9.80665
"""m/s^2: an accelerometer at rest reads -GRAVITY on body z (down)."""
BAD_KINDS = ("bad_magic", "truncated", "wrong_size", "bad_frame_rate")


class BadFrame(ValueError):
    """A datagram that is not a servo frame; `kind` is one of BAD_KINDS."""

    def __init__(self, kind: str):
        super().__init__(kind)
        self.kind = kind


@dataclass(frozen=True)
class ServoFrame:
    frame_rate: int
    """Hz: the time step the firmware asks for is 1 / frame_rate."""
    frame_count: int
    pwm: tuple[int, ...]
    """16 or 32 servo outputs, us (0: output not driven)."""


def parse_servo_frame(data: bytes) -> ServoFrame:
    """Decode one servo frame, or raise BadFrame naming what is wrong with it."""
    if len(data) < 2:
        raise BadFrame("truncated")
    size = FRAME_SIZES.get(int.from_bytes(data[:2], "little"))
    if size is None:
        raise BadFrame("bad_magic")
    if len(data) != size:
        raise BadFrame("truncated" if len(data) < size else "wrong_size")
    _, frame_rate, frame_count = _HEADER.unpack_from(data)
    if frame_rate == 0:
        raise BadFrame("bad_frame_rate")
    return ServoFrame(frame_rate, frame_count, struct.unpack_from(f"<{(size - _HEADER.size) // 2}H", data, _HEADER.size))


def state_line(time_s: float, north: float, east: float, heading: float, velocity_ned: tuple[float, float],
               yaw_rate: float, accel_body_xy: tuple[float, float]) -> bytes:
    """The JSON state the firmware takes, framed by newlines, compact (its parser needs that).

    Formatted by hand: the same text as json.dumps(..., separators=(",", ":")) for finite floats
    (repr), at a fifth of its cost, 1,200 times per simulated second."""
    return (f'\n{{"timestamp":{time_s!r},"imu":{{"gyro":[0.0,0.0,{yaw_rate!r}],'
            f'"accel_body":[{accel_body_xy[0]!r},{accel_body_xy[1]!r},{-GRAVITY!r}]}},'
            f'"position":[{north!r},{east!r},0.0],"attitude":[0.0,0.0,{heading!r}],'
            f'"velocity":[{velocity_ned[0]!r},{velocity_ned[1]!r},0.0]}}\n').encode()


class JsonPhysics:
    """The protocol without sockets: `handle(datagram)` returns the reply (or None)."""

    def __init__(self, config: Config, seed: int | None = None):
        self.config = config
        self.fw = config.firmware_json
        self.seed = config.sim.seed if seed is None else seed
        self.counters: collections.Counter[str] = collections.Counter()
        """frames, steps, repeats, gaps, lost_frames, resets."""
        self.bad_frames: collections.Counter[str] = collections.Counter()
        self.channels: int | None = None
        self.frame_rate_hz: int | None = None
        self.total_time_s = 0.0
        self.last_count: int | None = None
        self.last_reply: bytes | None = None
        self._reset_world()

    def _reset_world(self) -> None:
        """A fresh world (vehicle at the start, at rest: the firmware initialises on a still vehicle)."""
        sim = self.config.sim
        self.world = World(self.config, self.seed)
        self.world.vehicle.reset(sim.start_north, sim.start_east, math.radians(sim.start_heading_deg), 0.0)
        self.time_s = 0.0
        self.rudder_rad = 0.0
        self.shaft_command_rpm = 0.0

    def handle(self, data: bytes) -> bytes | None:
        try:
            frame = parse_servo_frame(data)
        except BadFrame as bad:
            self.bad_frames[bad.kind] += 1
            return None
        self.counters["frames"] += 1
        self.channels, self.frame_rate_hz = len(frame.pwm), frame.frame_rate
        last = self.last_count
        if last is not None and frame.frame_count == last:
            self.counters["repeats"] += 1
            return self.last_reply
        if last is not None and frame.frame_count < last:
            self.counters["resets"] += 1
            log.warning("frame_count went back from %d to %d: firmware rebooted, vehicle reset", last, frame.frame_count)
            self._reset_world()
        elif last is not None and frame.frame_count > last + 1:
            self.counters["gaps"] += 1
            self.counters["lost_frames"] += frame.frame_count - last - 1
        self.last_count = frame.frame_count
        self.last_reply = self._step(frame)
        return self.last_reply

    def _servo(self, frame: ServoFrame, channel: int, lo: int, trim: int, hi: int) -> float:
        """-1..1 of a 1-based servo output; not driven (0) or not in the frame -> trim."""
        pwm = frame.pwm[channel - 1] if channel <= len(frame.pwm) else 0
        return pwm_fraction(pwm, lo, trim, hi) if pwm else 0.0

    def _step(self, frame: ServoFrame) -> bytes:
        fw, vehicle = self.fw, self.world.vehicle
        dt = min(1.0 / frame.frame_rate, fw.max_step_s)
        self.rudder_rad = vehicle.rudder_limit_rad * self._servo(
            frame, fw.steering_channel, fw.steering_pwm_min, fw.steering_pwm_trim, fw.steering_pwm_max)
        self.shaft_command_rpm = self.config.vehicle.propeller_max_rpm * self._servo(
            frame, fw.throttle_channel, fw.throttle_pwm_min, fw.throttle_pwm_trim, fw.throttle_pwm_max)
        vn0, ve0 = vehicle.velocity_ned
        self.time_s += dt
        self.total_time_s += dt
        measurement = self.world.advance_for(dt, self.time_s, self.rudder_rad, self.shaft_command_rpm)
        self.counters["steps"] += 1
        st = vehicle.state
        (vn, ve) = vehicle.velocity_ned
        an, ae = (vn - vn0) / dt, (ve - ve0) / dt  # acceleration over ground, NED, over this frame
        c, s = math.cos(st.heading), math.sin(st.heading)
        accel_body = (an * c + ae * s, ae * c - an * s)
        return state_line(self.time_s, st.north, st.east, st.heading, (vn, ve), measurement.yaw_rate, accel_body)


class JsonPhysicsServer:
    """JsonPhysics on a UDP socket: `run()` until `stop()` or `max_steps`; returns the summary."""

    def __init__(self, config: Config, address: tuple[str, int], seed: int | None = None, recorder: Any = None):
        self.physics = JsonPhysics(config, seed)
        self.address = address
        self.recorder = recorder
        self._truth_period_s = 1.0 / config.firmware_json.truth_hz if config.firmware_json.truth_hz else None
        self._next_truth_s = 0.0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(address)
        except OSError:
            self.sock.close()
            raise
        self.sock.settimeout(0.2)  # wake up to notice stop()
        self._stop = False
        self.peer: tuple[str, int] | None = None
        self.wall_time_s = 0.0

    def stop(self) -> None:
        self._stop = True

    def run(self, max_steps: int | None = None) -> dict[str, Any]:
        physics = self.physics
        log.info("ArduPilot JSON physics up on %s:%d (waiting for the firmware's servo frames)", *self.address)
        started = time.monotonic()
        try:
            while not self._stop and (max_steps is None or physics.counters["steps"] < max_steps):
                try:
                    data, sender = self.sock.recvfrom(65536)
                except socket.timeout:
                    continue
                except OSError as err:  # e.g. ICMP port unreachable from a peer that went away
                    physics.counters["socket_errors"] += 1
                    log.debug("recvfrom: %s", err)
                    continue
                resets = physics.counters["resets"]
                reply = physics.handle(data)
                if reply is None:
                    continue
                if sender != self.peer:
                    self.peer = sender
                    log.info("firmware at %s:%d: %d channels at %d Hz", *sender, physics.channels, physics.frame_rate_hz)
                if physics.counters["resets"] != resets:
                    self._next_truth_s = 0.0
                try:
                    self.sock.sendto(reply, sender)
                except OSError as err:
                    physics.counters["socket_errors"] += 1
                    log.debug("sendto %s: %s", sender, err)
                self._record_truth()
        finally:
            self.wall_time_s = time.monotonic() - started
            self.close()
        return self.summary()

    def _record_truth(self) -> None:
        """SIM_STATE-style truth into the run's recording, so the scene shows it beside the
        firmware's own estimate (which the learner records from the firmware's telemetry)."""
        physics = self.physics
        if self.recorder is None or self._truth_period_s is None or physics.time_s < self._next_truth_s:
            return
        self._next_truth_s = physics.time_s + self._truth_period_s
        st = physics.world.vehicle.state
        self.recorder.set_time(time_s=physics.time_s)
        self.recorder.log_truth(st.north, st.east)

    def summary(self) -> dict[str, Any]:
        physics = self.physics
        counters = physics.counters
        return {
            "command": "sim", "mode": "ardupilot-json", "address": "%s:%d" % self.address,
            **{key: counters[key] for key in ("frames", "steps", "repeats", "gaps", "lost_frames", "resets")},
            "bad_frames": {kind: physics.bad_frames[kind] for kind in BAD_KINDS},
            "socket_errors": counters["socket_errors"],
            "channels": physics.channels, "frame_rate_hz": physics.frame_rate_hz,
            "sim_time_s": round(physics.total_time_s, 6), "wall_time_s": round(self.wall_time_s, 3),
        }

    def close(self) -> None:
        self.sock.close()
        if self.recorder is not None:
            self.recorder.close()
