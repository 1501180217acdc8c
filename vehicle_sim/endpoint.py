"""The vehicle's MAVLink endpoint: the process that behaves like an AUV and its autopilot.

It owns the sockets, the clock (real time x speed factor, or lockstep), the streams, the commands
and the failsafe; the physics is in `vehicle_sim.world`. Everything it receives goes through
`handle(msg)`; nothing a peer sends can crash it: bad frames, foreign senders, out-of-range
values and unknown commands are counted (`counters`), reported in STATUSTEXT and SYS_STATUS
(errors_count1 = bad datagrams, errors_count2 = refused inputs), and refused commands are
answered with COMMAND_ACK DENIED / UNSUPPORTED.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import select
import time
from typing import Any

from auv_sil.config import Config
from auv_sil.geodesy import GeodeticOrigin
from auv_sil.mav import (MANUAL_CONTROL_INVALID, MAV_CMD_SIM_RESET, MAV_CMD_SIM_STEP, PWM_IGNORE,
                         PWM_RELEASE, connect, encoder, mavlink, pack, read_messages)
from auv_sil import signing
from auv_sil.signing import load_key
from auv_sil.tlog import TlogWriter
from vehicle_sim.telemetry import TelemetryBuilder, pwm_to_normalised
from vehicle_sim.world import World

log = logging.getLogger("vehicle_sim")

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

# Counters that mean "someone sent us something we refused" (SYS_STATUS errors_count2).
REFUSED_COUNTERS = ("foreign_sender", "out_of_range", "non_finite", "denied_command",
                    "unsupported_command", "step_out_of_order", "wrong_target", "signing_refused")


def open_sim_recorder(config: Config):
    """The sim's part of the run's rerun recording (beside the tlog), when a recording id is set."""
    if not config.recording.recording_id:
        return None
    from pathlib import Path

    from auv_sil.recording import Recorder, part_path

    directory = Path(config.sim.tlog).parent if config.sim.tlog else Path(".")
    return Recorder.open(config.recording, None, "sim", save_path=part_path(directory, "sim"))


class VehicleEndpoint:
    """The simulator process: world + MAVLink links + clock. Call `run()`."""

    def __init__(self, config: Config, outputs: tuple[str, ...] | list[str] | None = None,
                 seed: int | None = None):
        sim = config.sim
        self.config, self.sim = config, sim
        self.lockstep = sim.clock == "lockstep"
        self.speed_factor = sim.speed_factor
        self.world = World(config, sim.seed if seed is None else seed)
        self.origin = GeodeticOrigin(sim.origin_lat_deg, sim.origin_lon_deg, sim.origin_alt_m)
        self.telemetry = TelemetryBuilder(self.world, sim, self.origin)
        self.period_us = round(sim.control_period_s * 1e6)
        self.intervals_us: dict[int, int | None] = {
            msg_id: (round(1e6 / hz) if hz > 0 else None)
            for msg_id, hz in self.telemetry.default_rates_hz().items()
        }
        self.next_due_us: dict[int, int] = {msg_id: 0 for msg_id in self.intervals_us}
        self.mav = encoder(sim.system_id, sim.component_id)
        self.links = [connect(c, sim.system_id, sim.component_id) for c in (outputs or sim.outputs)]
        if sim.signing_key_file:
            key = load_key(sim.signing_key_file, "sim.signing_key_file")
            signing.sign(self.mav, key, link_id=0)
            for link_id, link in enumerate(self.links):
                signing.sign(link.mav, key, link_id, sign_outgoing=False)
        self.tlog = TlogWriter(sim.tlog or None)
        self.recorder = open_sim_recorder(config)
        self.counters: collections.Counter[str] = collections.Counter()
        self.armed = False
        self.failsafe = False
        self.last_setpoint_clock: float | None = None
        self.last_controller_heartbeat: float | None = None
        self.last_reset_id: int | None = None
        self.frame_cache: list[bytes] = []  # datagrams of the last lockstep frame, for resends
        self._capturing = False
        self._bundle: list[bytes] | None = None  # frames waiting to go out as one datagram
        self._stop = False
        self._reported_counters: dict[str, int] = {}

    # ------------------------------------------------------------------ output
    def emit(self, msg: Any) -> None:
        """Pack once, send on every link, log to the tlog, and keep for a lockstep resend."""
        if msg is None:
            return
        frame = pack(self.mav, msg)
        self.tlog.write(frame)
        if self._capturing:
            self.frame_cache.append(frame)
        if self._bundle is not None:
            self._bundle.append(frame)
            return
        for link in self.links:
            link.write(frame)

    @contextlib.contextmanager
    def one_datagram(self):
        """Everything emitted inside goes out as one datagram per link: a lockstep step's
        telemetry and its ack then arrive together or not at all (and cost one wake-up)."""
        self._bundle = []
        try:
            yield self._bundle
        finally:
            data, self._bundle = b"".join(self._bundle), None
            if data:
                for link in self.links:
                    link.write(data)

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        log.info("STATUSTEXT: %s", text)
        if self.recorder is not None:
            from auv_sil.recording import severity_level

            self.recorder.log_event(text, severity_level(severity), time_s=self.world.time_s)
        self.emit(mavlink.MAVLink_statustext_message(severity, text[:50].encode()))

    def ack(self, command: int, result: int, msg: Any, result_param2: int = 0) -> None:
        self.emit(mavlink.MAVLink_command_ack_message(
            command, result, 0, result_param2, msg.get_srcSystem(), msg.get_srcComponent()))

    def heartbeat(self) -> None:
        base_mode = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.failsafe:
            status = mavlink.MAV_STATE_CRITICAL
        else:
            status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        self.emit(mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_GENERIC, base_mode, 0, status, 3))

    def emit_due_streams(self) -> None:
        """Send every stream whose interval (in simulated time) has elapsed."""
        now_us = self.world.step_count * self.period_us
        for msg_id, interval in self.intervals_us.items():
            if interval is None or now_us < self.next_due_us[msg_id]:
                continue
            self.next_due_us[msg_id] += interval
            if self.next_due_us[msg_id] <= now_us:
                self.next_due_us[msg_id] = now_us + interval
            self.emit(self.telemetry.builders[msg_id]())

    def emit_all_streams(self) -> None:
        for msg_id, interval in self.intervals_us.items():
            if interval is not None:
                self.emit(self.telemetry.builders[msg_id]())

    # ------------------------------------------------------------------ clock
    def failsafe_clock(self) -> float:
        """Failsafe time base: simulated time in real-time mode (as SITL), wall time in lockstep."""
        return time.monotonic() if self.lockstep else self.world.time_s

    def rudder_active(self) -> bool:
        return self.armed and not self.failsafe

    def step(self) -> None:
        """One control period of physics, then the telemetry that fell due."""
        self.check_failsafe()
        self.world.step(self.rudder_active())
        self.telemetry.note_step()
        self.emit_due_streams()

    def check_failsafe(self) -> None:
        if self.failsafe or not self.armed or self.last_setpoint_clock is None:
            return
        now = self.failsafe_clock()
        timeout = self.sim.failsafe_timeout_s
        setpoint_age = now - self.last_setpoint_clock
        heartbeat_lost = (self.last_controller_heartbeat is not None
                          and time.monotonic() - self.last_controller_heartbeat > timeout)
        if setpoint_age > timeout or heartbeat_lost:
            self.failsafe = True
            self.world.set_rudder(0.0)
            self.counters["failsafe"] += 1
            why = "heartbeat" if heartbeat_lost else "setpoint"
            if heartbeat_lost:  # watch heartbeats again only once the controller sends them again
                self.last_controller_heartbeat = None
            self.statustext(f"FAILSAFE: no {why} for {timeout:g}s, rudder neutral",
                            mavlink.MAV_SEVERITY_CRITICAL)

    def setpoint(self, normalised: float) -> None:
        """A rudder setpoint from the controller (already validated and clamped)."""
        self.world.set_rudder(normalised)
        self.last_setpoint_clock = self.failsafe_clock()
        if self.failsafe:
            self.failsafe = False
            self.statustext("Failsafe cleared: setpoints resumed", mavlink.MAV_SEVERITY_NOTICE)

    # ------------------------------------------------------------------ input
    def poll(self, timeout_s: float) -> None:
        """Wait up to timeout_s for datagrams on any link and handle all that arrived."""
        fds = [link.fd for link in self.links if link.fd is not None]
        try:
            readable, _, _ = select.select(fds, [], [], max(0.0, timeout_s))
        except InterruptedError:
            return
        for link in self.links:
            if link.fd in readable:
                self.drain(link)

    def drain(self, link: Any) -> None:
        for _ in range(1000):  # bounded: a flood cannot starve the clock
            try:
                msgs, bad, more = read_messages(link)
            except Exception as err:  # a parser bug must not take the vehicle down
                self.counters["parser_error"] += 1
                log.debug("parser error: %r", err)
                continue
            self.counters["bad_datagram"] += bad
            for msg in msgs:
                self.tlog.write(msg.get_msgbuf())
                self.handle(msg)
            if not more:
                return

    def handle(self, msg: Any) -> None:
        kind = msg.get_type()
        src = msg.get_srcSystem()
        if src == self.sim.controller_system_id and self.last_controller_heartbeat is not None:
            # any frame from the controller proves it alive: a lossy link that drops two
            # heartbeats in a row must not trip the failsafe while lockstep frames keep coming
            self.last_controller_heartbeat = time.monotonic()
        if kind == "HEARTBEAT":
            if src == self.sim.controller_system_id:
                self.last_controller_heartbeat = time.monotonic()
            return
        handler = self.HANDLERS.get(kind)
        if handler is not None:
            handler(self, msg)

    def _from_controller(self, msg: Any) -> bool:
        if msg.get_srcSystem() != self.sim.controller_system_id:
            self.counters["foreign_sender"] += 1
            return False
        return True

    def _targets_us(self, msg: Any) -> bool:
        target = getattr(msg, "target_system", getattr(msg, "target", 0))  # MANUAL_CONTROL: `target`
        if target not in (0, self.sim.system_id):
            self.counters["wrong_target"] += 1
            return False
        return True

    def on_rc_override(self, msg: Any) -> None:
        if not (self._targets_us(msg) and self._from_controller(msg)):
            return
        channel = self.sim.rudder_channel
        pwm = getattr(msg, f"chan{channel}_raw", PWM_IGNORE)
        release = PWM_RELEASE if channel <= 8 else PWM_IGNORE - 1
        if pwm == release:
            self.setpoint(0.0)
            return
        if pwm in (PWM_IGNORE, 0):
            return
        if not self.sim.pwm_min <= pwm <= self.sim.pwm_max:
            self.counters["out_of_range"] += 1
        self.setpoint(pwm_to_normalised(pwm, self.sim))

    def on_manual_control(self, msg: Any) -> None:
        if not (self._targets_us(msg) and self._from_controller(msg)):
            return
        if msg.r == MANUAL_CONTROL_INVALID:
            return
        if not -1000 <= msg.r <= 1000:
            self.counters["out_of_range"] += 1
        self.setpoint(max(-1000, min(1000, msg.r)) / 1000.0)

    def on_command(self, msg: Any) -> None:
        if not self._targets_us(msg):
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            params += [float(msg.x), float(msg.y), float(msg.z)]
        else:
            params += [msg.param5, msg.param6, msg.param7]
        command = msg.command
        handler = self.COMMANDS.get(command)
        if handler is None:
            self.counters["unsupported_command"] += 1
            self.ack(command, UNSUPPORTED, msg)
            return
        controlling = command not in (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                      mavlink.MAV_CMD_REQUEST_MESSAGE,
                                      mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
                                      mavlink.MAV_CMD_GET_HOME_POSITION)
        if controlling and not self._from_controller(msg):
            self.ack(command, DENIED, msg)
            return
        handler(self, msg, params)

    # ------------------------------------------------------------------ commands
    def cmd_arm(self, msg: Any, p: list[float]) -> None:
        if p[0] not in (0.0, 1.0):
            self.counters["out_of_range"] += 1
            self.ack(msg.command, DENIED, msg)
            return
        armed = p[0] == 1.0
        if armed != self.armed:
            self.armed = armed
            self.failsafe = False
            self.last_setpoint_clock = None
            self.world.set_rudder(0.0)
            self.statustext("Armed" if armed else "Disarmed", mavlink.MAV_SEVERITY_NOTICE)
        self.ack(msg.command, ACCEPTED, msg)

    def cmd_set_servo(self, msg: Any, p: list[float]) -> None:
        servo, pwm = p[0], p[1]
        if not (math.isfinite(servo) and math.isfinite(pwm)):
            self.counters["non_finite"] += 1
            self.ack(msg.command, DENIED, msg)
            return
        if int(servo) != self.sim.rudder_servo or not 800 <= pwm <= 2200:
            self.counters["denied_command"] += 1
            self.ack(msg.command, DENIED, msg)
            return
        if not self.sim.pwm_min <= pwm <= self.sim.pwm_max:
            self.counters["out_of_range"] += 1
        self.setpoint(pwm_to_normalised(round(pwm), self.sim))
        self.ack(msg.command, ACCEPTED, msg)

    def cmd_set_actuator(self, msg: Any, p: list[float]) -> None:
        value, actuator_set = p[0], p[6]
        if actuator_set != 0:
            self.counters["denied_command"] += 1
            self.ack(msg.command, DENIED, msg)
            return
        if math.isnan(value):  # PX4: NaN = leave this actuator alone
            self.ack(msg.command, ACCEPTED, msg)
            return
        if not math.isfinite(value):
            self.counters["non_finite"] += 1
            self.ack(msg.command, DENIED, msg)
            return
        if not -1.0 <= value <= 1.0:
            self.counters["out_of_range"] += 1
        self.setpoint(max(-1.0, min(1.0, value)))
        self.ack(msg.command, ACCEPTED, msg)

    def cmd_sim_step(self, msg: Any, p: list[float]) -> None:
        if not self.lockstep:  # UNSUPPORTED (not DENIED) tells a controller we run in real time
            self.counters["unsupported_command"] += 1
            self.ack(msg.command, UNSUPPORTED, msg, self.world.step_count)
            return
        with self.one_datagram() as bundle:
            self._sim_step(msg, p[0], p[1], bundle)

    def _sim_step(self, msg: Any, frame: float, rudder: float, bundle: list[bytes]) -> None:
        if frame == self.world.step_count + 1:
            if math.isfinite(rudder):
                if not -1.0 <= rudder <= 1.0:
                    self.counters["out_of_range"] += 1
                self.setpoint(max(-1.0, min(1.0, rudder)))
            elif not math.isnan(rudder):
                self.counters["non_finite"] += 1
            self.frame_cache = []
            self._capturing = True
            try:
                self.step()
            finally:
                self._capturing = False
        elif frame == self.world.step_count:
            self.counters["step_resent"] += 1
            # what the step sent the first time, byte for byte but re-signed when signing (fresh
            # timestamps: the old bytes would be refused as replays); same sequence numbers
            bundle.extend(signing.resign_all(self.mav, self.frame_cache))
        else:
            if frame >= 0:  # frame -1 is the documented "which step are you at?" query
                self.counters["step_out_of_order"] += 1
            self.ack(msg.command, DENIED, msg, self.world.step_count)
            return
        self.ack(msg.command, ACCEPTED, msg, self.world.step_count)

    def cmd_sim_reset(self, msg: Any, p: list[float]) -> None:
        north, east, heading_deg, speed, reset_id, force, noise_seed = p[:7]
        if not all(math.isfinite(v) for v in (north, east, heading_deg, speed, reset_id, force, noise_seed)):
            self.counters["non_finite"] += 1
            self.ack(msg.command, DENIED, msg)
            return
        if not (abs(north) < 1e6 and abs(east) < 1e6 and 0 <= speed <= 3.0):
            self.counters["out_of_range"] += 1
            self.statustext("SIM_RESET refused: pose or speed out of range", mavlink.MAV_SEVERITY_WARNING)
            self.ack(msg.command, DENIED, msg)
            return
        if self.armed and not self.lockstep and force != 1.0:
            self.counters["denied_command"] += 1
            self.statustext("SIM_RESET refused: armed in real time (force=1)", mavlink.MAV_SEVERITY_WARNING)
            self.ack(msg.command, DENIED, msg)
            return
        rid = int(reset_id)
        if rid == 0 or rid != self.last_reset_id:
            self.last_reset_id = rid
            if noise_seed > 0:
                self.world.reseed(int(noise_seed))
            self.world.reset(north, east, math.radians(heading_deg), speed)
            self.telemetry.last_fix = None  # a fix from before the reset describes another pose
            self.counters["reset"] += 1
            now_us = self.world.step_count * self.period_us
            for msg_id, interval in self.intervals_us.items():  # streams restart in phase with the episode
                self.next_due_us[msg_id] = now_us + (interval or 0)
            self.frame_cache = []
            self._capturing = True
            try:
                self.emit_all_streams()
            finally:
                self._capturing = False
        self.ack(msg.command, ACCEPTED, msg, self.world.step_count)

    def cmd_set_message_interval(self, msg: Any, p: list[float]) -> None:
        msg_id, interval_us = int(p[0]) if math.isfinite(p[0]) else -1, p[1]
        if msg_id not in self.intervals_us or not math.isfinite(interval_us) or interval_us > 2**31 - 1:
            self.counters["denied_command"] += 1
            self.ack(msg.command, DENIED if msg_id in self.intervals_us else UNSUPPORTED, msg)
            return
        if interval_us < 0:
            self.intervals_us[msg_id] = None
        elif interval_us == 0:
            hz = self.telemetry.default_rates_hz()[msg_id]
            self.intervals_us[msg_id] = round(1e6 / hz) if hz > 0 else None
        else:
            self.intervals_us[msg_id] = max(1000, round(interval_us))
        self.next_due_us[msg_id] = self.world.step_count * self.period_us
        self.ack(msg.command, ACCEPTED, msg)

    def cmd_get_message_interval(self, msg: Any, p: list[float]) -> None:
        msg_id = int(p[0]) if math.isfinite(p[0]) else -1
        if msg_id not in self.intervals_us:
            self.ack(msg.command, UNSUPPORTED, msg)
            return
        self.ack(msg.command, ACCEPTED, msg)
        self.emit(mavlink.MAVLink_message_interval_message(msg_id, self.intervals_us[msg_id] or -1))

    def cmd_get_home_position(self, msg: Any, p: list[float]) -> None:
        """MAV_CMD_GET_HOME_POSITION (deprecated, but MAVProxy sends it every 2 s): as ArduPilot."""
        self.ack(msg.command, ACCEPTED, msg)
        self.emit(self.telemetry.home_position())

    def cmd_request_message(self, msg: Any, p: list[float]) -> None:
        msg_id = int(p[0]) if math.isfinite(p[0]) else -1
        builder = self.telemetry.builders.get(msg_id)
        if builder is None:
            self.ack(msg.command, UNSUPPORTED, msg)
            return
        reply = builder()
        self.ack(msg.command, ACCEPTED if reply is not None else FAILED, msg)
        self.emit(reply)

    HANDLERS = {
        "RC_CHANNELS_OVERRIDE": on_rc_override,
        "MANUAL_CONTROL": on_manual_control,
        "COMMAND_LONG": on_command,
        "COMMAND_INT": on_command,
    }
    COMMANDS = {
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM: cmd_arm,
        mavlink.MAV_CMD_DO_SET_SERVO: cmd_set_servo,
        mavlink.MAV_CMD_DO_SET_ACTUATOR: cmd_set_actuator,
        MAV_CMD_SIM_STEP: cmd_sim_step,
        MAV_CMD_SIM_RESET: cmd_sim_reset,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: cmd_set_message_interval,
        mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: cmd_get_message_interval,
        mavlink.MAV_CMD_REQUEST_MESSAGE: cmd_request_message,
        mavlink.MAV_CMD_GET_HOME_POSITION: cmd_get_home_position,
    }

    # ------------------------------------------------------------------ main loop
    def report_counters(self) -> None:
        """STATUSTEXT + log line when the bad-input counters changed since the last report."""
        self._count_signing_refusals()
        refused = sum(self.counters[k] for k in REFUSED_COUNTERS)
        uint16 = 0xFFFF  # SYS_STATUS errors_count* are uint16: saturate, never overflow the packer
        self.telemetry.error_counts = (min(uint16, self.counters["bad_datagram"] + self.counters["parser_error"]),
                                       min(uint16, refused), min(uint16, self.counters["failsafe"]), 0)
        # only counts that are not zero (reading a counter above creates it at 0), and only when
        # they changed: an episode reset alone is not bad input
        bad = {k: v for k, v in self.counters.items()
               if v and (k in REFUSED_COUNTERS or k in ("bad_datagram", "parser_error"))}
        if bad == self._reported_counters:
            return
        self._reported_counters = bad
        if bad:
            summary = " ".join(f"{k}={v}" for k, v in sorted(bad.items()))
            log.warning("input refused or malformed: %s", summary)
            self.statustext(f"bad input: {summary}"[:50], mavlink.MAV_SEVERITY_WARNING)

    def stop(self) -> None:
        self._stop = True

    def run(self, max_steps: int | None = None) -> dict[str, Any]:
        """Serve until stop() (or a signal) or max_steps; returns the summary."""
        wall_period = self.sim.control_period_s / self.speed_factor
        next_step = time.monotonic()
        next_heartbeat = time.monotonic()
        next_report = time.monotonic() + self.sim.status_report_s
        self.statustext(f"auv-sil vehicle up ({'lockstep' if self.lockstep else 'real time'})")
        try:
            while not self._stop and (max_steps is None or self.world.step_count < max_steps):
                now = time.monotonic()
                if now >= next_heartbeat:
                    self.heartbeat()
                    next_heartbeat = now + 1.0
                if self.sim.status_report_s and now >= next_report:
                    self.report_counters()
                    next_report = now + self.sim.status_report_s
                if self.lockstep:
                    self.check_failsafe()
                    self.poll(min(next_heartbeat - now, 0.1))
                    continue
                if now >= next_step:
                    self.step()
                    next_step += wall_period
                    if now - next_step > 1.0:  # fell far behind: skip ahead rather than spiral
                        self.counters["overrun"] += 1
                        next_step = now + wall_period
                    continue
                self.poll(min(next_step, next_heartbeat) - now)
        finally:
            self.close()
        return self.summary()

    def _count_signing_refusals(self) -> None:
        if self.sim.signing_key_file:
            for key in ("signing_refused", "bad_signature", "replayed"):
                self.counters[key] = sum(signing.refusals(link.mav)[key] for link in self.links)

    def summary(self) -> dict[str, Any]:
        self._count_signing_refusals()
        return {
            "command": "sim",
            "clock": self.sim.clock,
            "steps": self.world.step_count,
            "sim_time_s": round(self.world.time_s, 6),
            "tlog": str(self.tlog.path) if self.tlog.path else None,
            "counters": dict(sorted(self.counters.items())),
        }

    def close(self) -> None:
        self.tlog.close()
        if self.recorder is not None:
            self.recorder.close()
        for link in self.links:
            try:
                link.close()
            except OSError:
                pass
