"""`auv-sil replay FILE.tlog`: any MAVLink telemetry log as the run's rerun scene.

Reads a .tlog (ours, or one MAVProxy or QGroundControl recorded on a real vehicle: 8-byte
big-endian epoch microseconds + a MAVLink frame, per message) and writes the same entities the
live recorder writes (auv_sil.recording), so a replay and a live run look alike in the viewer:

* the vehicle: the system id with the most ATTITUDE / position messages (or `system=`);
  everything else is ignored, except STATUSTEXT (an event from any sender) and NAMED_VALUE_FLOAT
  HUMAN_RWD (the station's human reward, auv_sil.feedback) and learner status values.
* track (`world/auv/estimate`): GLOBAL_POSITION_INT in local NED about GPS_GLOBAL_ORIGIN, else
  HOME_POSITION, else the origin of the run's config (when one is used), else the first fix; a
  vehicle without GLOBAL_POSITION_INT gives LOCAL_POSITION_NED as it is. Truth
  (`world/auv/truth`) from SIM_STATE when present (simulators only). Heading
  (`world/auv/heading`, `plots/heading`, and the vehicle outline `world/auv/hull`) from ATTITUDE;
  rudder (`plots/rudder_pwm`, and `plots/rudder` in degrees) from SERVO_OUTPUT_RAW of the
  steering output (`Steering`: our simulator's servo and PWM range, or for another autopilot's
  profile, e.g. ArduPilot Rover's SERVO1, the profile's channel, PWM range and full deflection).
  STATUSTEXT and arming changes -> `events/replay`.
* the path (`world/path`), and with it d, the LOS points P and S, course error and the
  cross-track error, when a config is given (`path_config`), the tlog's directory holds a run's
  `config.yaml`, or `--set path.<key>=...` says which path.
* the layout (auv_sil/recording_layout.py) opens at the end of the log.
* timelines: `sim_time` = the vehicle's time_boot_ms (continued across a reboot), `wall_time` =
  the tlog's receive time, `episode` counted from accepted SIM_RESETs, `step` from SIM_STEP acks
  (lockstep runs of our simulator).
"""

from __future__ import annotations

import collections
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from auv_sil.config import ConfigError, load_config
from auv_sil.feedback import HUMAN_REWARD, name_of
from auv_sil.geodesy import GeodeticOrigin
from auv_sil.mav import MAV_CMD_SIM_RESET, MAV_CMD_SIM_STEP, mavlink, mavutil
from auv_sil.recording import Recorder, recording_id_for, severity_level
from autopilot_bridge.rudder_activity import rudder_activity

log = logging.getLogger("auv_sil_cli.replay")

TELEMETRY = ("ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED")
STATUS_SERIES = {"EPSILON": "epsilon", "REWARD": "env_reward", "LOSS": "loss"}
"""Learner status (NAMED_VALUE_FLOAT, auv_sil.feedback.STATUS_FIELDS) -> plots/<name>."""
REBOOT_JUMP_MS = 5000
"""time_boot_ms going back by more than this is a reboot (fix times may lag a little)."""


class ReplayError(ValueError):
    """The file is not a telemetry log we can replay (bad input, exit 2)."""


def _text(value: Any) -> str:
    if isinstance(value, (bytes, bytearray)):
        value = value.decode(errors="replace")
    return str(value).rstrip("\x00")


def _messages(path: Path):
    """Every parsed message of a tlog (BAD_DATA skipped), with its receive time `_timestamp`."""
    try:
        mlog = mavutil.mavlink_connection(str(path), notimestamps=False, robust_parsing=True)
    except (OSError, ValueError) as err:
        raise ReplayError(f"{path}: cannot open as a telemetry log: {err}") from None
    try:
        while True:
            try:
                msg = mlog.recv_msg()
            except Exception as err:  # a corrupt tail must not lose what was read
                log.warning("%s: stopped reading at a corrupt frame: %s", path, err)
                return
            if msg is None:
                return
            if msg.get_type() != "BAD_DATA":
                yield msg
    finally:
        mlog.close()


class _Clock:
    """The vehicle clock in seconds from time_boot_ms, continued across reboots."""

    def __init__(self) -> None:
        self.offset_s = 0.0
        self.last_ms: int | None = None
        self.now = 0.0

    def at_boot_ms(self, ms: int) -> float:
        if self.last_ms is not None and ms < self.last_ms - REBOOT_JUMP_MS:
            self.offset_s += self.last_ms / 1000.0  # rebooted: carry on after the old clock
            self.last_ms = ms
        elif self.last_ms is None or ms > self.last_ms:
            self.last_ms = ms
        t = self.offset_s + ms / 1000.0
        self.now = max(self.now, t)
        return t


class _Scan:
    """What pass 1 learns: the vehicle, the origin messages, which position message to use."""

    def __init__(self, path: Path, system: int | None):
        counts: collections.Counter[tuple[int, str]] = collections.Counter()
        self.total = 0
        self.gps_origin = self.home = self.first_global = None
        self.first_wall: float | None = None
        self.last_wall: float | None = None
        firsts: dict[tuple[int, str], Any] = {}
        for msg in _messages(path):
            self.total += 1
            stamp = getattr(msg, "_timestamp", None)
            if stamp is not None:
                self.first_wall = stamp if self.first_wall is None else self.first_wall
                self.last_wall = stamp
            kind, src = msg.get_type(), msg.get_srcSystem()
            if kind in TELEMETRY or kind in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
                counts[(src, kind)] += 1
                if kind == "GLOBAL_POSITION_INT" and msg.lat == 0 and msg.lon == 0:
                    counts[(src, kind)] -= 1  # no fix yet
                    continue
                firsts.setdefault((src, kind), msg)
        if self.total == 0:
            raise ReplayError(f"{path}: no MAVLink messages (not a .tlog?)")
        per_system = collections.Counter()
        for (src, kind), n in counts.items():
            if kind in TELEMETRY:
                per_system[src] += n
        if system is None:
            if not per_system:
                raise ReplayError(f"{path}: no vehicle telemetry ({', '.join(TELEMETRY)}) in {self.total} messages")
            system = per_system.most_common(1)[0][0]
        elif per_system[system] == 0:
            raise ReplayError(f"{path}: system {system} sent no {', '.join(TELEMETRY)} "
                              f"(systems with telemetry: {sorted(per_system) or 'none'})")
        self.system = system
        self.gps_origin = firsts.get((system, "GPS_GLOBAL_ORIGIN"))
        self.home = firsts.get((system, "HOME_POSITION"))
        self.first_global = firsts.get((system, "GLOBAL_POSITION_INT"))
        self.position_type = "GLOBAL_POSITION_INT" if counts[(system, "GLOBAL_POSITION_INT")] > 0 else (
            "LOCAL_POSITION_NED" if counts[(system, "LOCAL_POSITION_NED")] > 0 else None)


def find_run_config(tlog: Path) -> Path | None:
    """The run's config.yaml beside the tlog (runs/<run>/learner.tlog), if there is one."""
    candidate = tlog.resolve().parent / "config.yaml"
    return candidate if candidate.is_file() else None


def replay_tlog(tlog: str | Path, save: str | Path | None = None, path_config: str | Path | None = None,
                overrides: list[str] | tuple[str, ...] = (), system: int | None = None,
                connect: str | bool | None = None, spawn: bool = False) -> dict[str, Any]:
    """Turn a .tlog into a rerun recording (file `save`, default FILE.rrd; and/or a viewer).
    Returns the JSON summary. Raises ReplayError (or ConfigError) on bad input."""
    from autopilot_bridge.geometry import wrap_angle
    from autopilot_bridge.guidance import LosGuidance, select_course
    from autopilot_bridge.paths import make_path

    tlog = Path(tlog)
    if not tlog.is_file():
        raise ReplayError(f"{tlog}: no such file")
    config_file = Path(path_config) if path_config else find_run_config(tlog)
    try:
        config = load_config(config_file, overrides)
    except ConfigError:
        if path_config:
            raise
        log.warning("%s: not a usable run config; replaying without the path", config_file)
        config_file, config = None, load_config(None, overrides)
    path_set = any(o.split("=", 1)[0].strip().startswith("path.") for o in overrides)
    path = make_path(config.path) if config_file or path_set else None
    guidance = LosGuidance.from_config(config.guidance) if path else None
    scan = _Scan(tlog, system)
    vehicle = scan.system

    # The local frame: the vehicle's own origin if it says, else the run's, else the first fix.
    if scan.gps_origin is not None:
        o = scan.gps_origin
        origin, origin_source = GeodeticOrigin(o.latitude * 1e-7, o.longitude * 1e-7, o.altitude / 1000), "GPS_GLOBAL_ORIGIN"
    elif scan.home is not None:
        h = scan.home
        origin, origin_source = GeodeticOrigin(h.latitude * 1e-7, h.longitude * 1e-7, h.altitude / 1000), "HOME_POSITION"
    elif config_file is not None:
        link = config.link
        origin, origin_source = GeodeticOrigin(link.origin_lat_deg, link.origin_lon_deg, link.origin_alt_m), "config"
    elif scan.first_global is not None:
        g = scan.first_global
        origin, origin_source = GeodeticOrigin(g.lat * 1e-7, g.lon * 1e-7, g.alt / 1000), "first_fix"
    else:
        origin, origin_source = None, "local_position_ned"

    save_path = Path(save) if save else tlog.with_suffix(".rrd")
    rec_cfg = config.recording
    recorder = Recorder.open(rec_cfg, recording_id_for(tlog), "replay", save_path=save_path,
                             connect=connect, spawn=spawn, name=f"replay of {tlog.name}",
                             control_period_s=config.link.control_period_s)
    if not recorder.enabled:
        raise ReplayError("recording is disabled (recording.enabled=false): nothing to replay into")
    if path is not None:
        recorder.log_path(path)

    steering = Steering.of(config)
    clock = _Clock()
    counts: collections.Counter[str] = collections.Counter()
    episode, last_reset_id, pending_reset_id = 0, None, None
    position: tuple[float, float] | None = None
    yaw: float | None = None
    last_fix_t: float | None = None
    armed: bool | None = None
    abs_d = [0.0, 0]  # this episode's sum of |d| and count: its tracking error at the next reset
    servo: list[tuple[float, float]] = []  # this episode's (vehicle time s, rudder rad) from the servo output
    servo_at_reset: list[int] = []  # len(servo) when a SIM_RESET was sent: what follows is the new pose's
    recorder.set_time(0.0, episode=episode)

    def end_episode() -> None:
        # the simulator answers a reset with the new pose's telemetry before its ack: those servo
        # samples (the rudder back at neutral) open the next episode, or the reset's jump would
        # count as rudder travel
        cut = servo_at_reset[-1] if servo_at_reset else len(servo)
        if abs_d[1]:
            recorder.log_episode_end(episode, abs_d[0] / abs_d[1], termination=f"{abs_d[1]} fixes",
                                     rudder_travel_deg_s=_servo_travel(servo[:cut]))
        abs_d[:] = [0.0, 0]
        del servo[:cut]
        servo_at_reset.clear()

    for msg in _messages(tlog):
        kind, src = msg.get_type(), msg.get_srcSystem()
        wall = getattr(msg, "_timestamp", None)
        if kind == "STATUSTEXT":
            text = _text(msg.text)
            recorder.set_time(clock.now, wall_time_s=wall)
            recorder.log_event(text if src == vehicle else f"[system {src}] {text}", severity_level(msg.severity))
            counts["statustext"] += 1
            continue
        if kind == "NAMED_VALUE_FLOAT":
            name = name_of(msg)
            if name == HUMAN_REWARD:
                recorder.set_time(wall_time_s=wall)
                recorder.log_human_reward(msg.value, clock.offset_s + msg.time_boot_ms / 1000.0,
                                          position=position, note=f"from system {src}")
                counts["human_reward"] += 1
            elif name in STATUS_SERIES:
                recorder.set_time(clock.offset_s + msg.time_boot_ms / 1000.0, wall_time_s=wall)
                recorder.log_scalar(STATUS_SERIES[name], msg.value)
            continue
        if kind == "COMMAND_LONG" and msg.command == MAV_CMD_SIM_RESET and msg.target_system == vehicle:
            pending_reset_id = msg.param5
            servo_at_reset[:] = [len(servo)]
            continue
        if src != vehicle:
            continue
        if kind == "ATTITUDE":
            t = clock.at_boot_ms(msg.time_boot_ms)
            recorder.set_time(t, wall_time_s=wall)
            if math.isfinite(msg.yaw):
                yaw = wrap_angle(msg.yaw)
                recorder.log_scalar("heading", math.degrees(yaw))
                if position is not None:
                    recorder.log_heading(*position, yaw)
                    recorder.log_vehicle(*position, yaw)
            counts["attitude"] += 1
        elif kind == scan.position_type:
            t = clock.at_boot_ms(msg.time_boot_ms)
            if kind == "GLOBAL_POSITION_INT":
                if msg.lat == 0 and msg.lon == 0:
                    continue
                north, east = origin.from_degE7(msg.lat, msg.lon)
                vn, ve = msg.vx / 100.0, msg.vy / 100.0
            else:
                north, east, vn, ve = msg.x, msg.y, msg.vx, msg.vy
            if not all(math.isfinite(v) for v in (north, east, vn, ve)):
                continue
            recorder.set_time(t, wall_time_s=wall)
            position = (north, east)
            recorder.log_estimate(north, east)
            counts["positions"] += 1
            if path is not None:
                dt = 0.0 if last_fix_t is None else max(0.0, t - last_fix_t)
                out = guidance.update(path, north, east, dt)
                heading = yaw if yaw is not None else math.atan2(ve, vn)
                course = select_course(config.guidance.course_source, heading, vn, ve,
                                       config.guidance.min_speed_for_course_m_s)
                recorder.log_los(north, east, (out.point.north, out.point.east), out.target)
                recorder.log_scalar("d", out.point.signed_distance)
                abs_d[0] += abs(out.point.signed_distance)
                abs_d[1] += 1
                recorder.log_scalar("cross_track", path.nearest_point(north, east).signed_distance)
                recorder.log_scalar("course_error", math.degrees(wrap_angle(out.desired_course - course)))
            last_fix_t = t
        elif kind == "SIM_STATE":
            if msg.lat_int == 0 and msg.lon_int == 0:
                continue
            if origin is None:  # LOCAL_POSITION_NED track and no geodetic origin: truth starts it
                origin, origin_source = GeodeticOrigin(msg.lat_int * 1e-7, msg.lon_int * 1e-7), "first_sim_state"
            north, east = origin.from_degE7(msg.lat_int, msg.lon_int)
            recorder.set_time(clock.now, wall_time_s=wall)
            recorder.log_truth(north, east)
            if path is not None:
                recorder.log_scalar("truth_cross_track", path.nearest_point(north, east).signed_distance)
            counts["truth"] += 1
        elif kind == "SERVO_OUTPUT_RAW":
            pwm = steering.pwm_of(msg)
            if pwm is not None:
                recorder.set_time(clock.now, wall_time_s=wall)
                recorder.log_scalar("rudder_pwm", pwm)
                recorder.log_scalar("rudder", steering.degrees(pwm))
                servo.append((clock.now, math.radians(steering.degrees(pwm))))
                counts["servo"] += 1
        elif kind == "HEARTBEAT":
            now_armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if armed is not None and now_armed != armed:
                recorder.set_time(clock.now, wall_time_s=wall)
                recorder.log_event("armed" if now_armed else "disarmed", "INFO")
            armed = now_armed
        elif kind == "COMMAND_ACK" and msg.result == mavlink.MAV_RESULT_ACCEPTED:
            if msg.command == MAV_CMD_SIM_RESET and (pending_reset_id is None or pending_reset_id != last_reset_id):
                last_reset_id = pending_reset_id
                recorder.set_time(clock.now, wall_time_s=wall)
                end_episode()
                episode += 1
                if guidance is not None:
                    guidance.reset()
                last_fix_t = None
                recorder.set_time(clock.now, episode=episode, wall_time_s=wall)
                recorder.log_event(f"episode {episode}: vehicle reset (SIM_RESET)", "INFO")
            elif msg.command == MAV_CMD_SIM_STEP:
                recorder.set_time(step=msg.result_param2)
    recorder.set_time(clock.now)
    end_episode()
    recorder.close()
    if counts["positions"] == 0 and counts["attitude"] == 0:
        raise ReplayError(f"{tlog}: system {vehicle} sent no usable telemetry")
    return {
        "command": "replay", "tlog": str(tlog), "rrd": str(save_path) if save_path else None,
        "recording_id": recorder.recording_id, "vehicle_system": vehicle, "messages": scan.total,
        "position_source": scan.position_type, "origin": origin_source,
        "path": config.path.task if path is not None else None,
        "config": str(config_file) if config_file else None,
        "positions": counts["positions"], "attitudes": counts["attitude"], "truth": counts["truth"],
        "servo": counts["servo"], "statustext": counts["statustext"], "human_rewards": counts["human_reward"],
        "episodes": episode, "vehicle_time_s": round(clock.now, 3),
        "wall_duration_s": round(scan.last_wall - scan.first_wall, 3) if scan.first_wall is not None else None,
    }



def _servo_travel(samples: list[tuple[float, float]]) -> float | None:
    """An episode's rudder travel (deg/s) from the servo output it logged: the figure the live
    run reports (autopilot_bridge.rudder_activity), over the servo's samples, spaced as they came
    (a real autopilot's SERVO_OUTPUT_RAW rate is its own). None under two samples."""
    if len(samples) < 2 or samples[-1][0] <= samples[0][0]:
        return None
    period_s = (samples[-1][0] - samples[0][0]) / (len(samples) - 1)
    return rudder_activity([rad for _, rad in samples], period_s)["rudder_travel_deg_s"]

@dataclass(frozen=True)
class Steering:
    """Which servo output steers and how its PWM maps to a rudder angle: our simulator's
    (`sim.rudder_servo`, `sim.pwm_*`, +-`vehicle.rudder_limit_deg`), or for another autopilot the
    profile's (servo `profile.rc_channel`, as ArduPilot Rover's SERVO1 follows RC1 steering,
    `profile.pwm_*`, +-`profile.full_deflection_deg`, `profile.reversed`)."""

    servo: int
    pwm_min: int
    pwm_trim: int
    pwm_max: int
    full_deg: float
    sign: float = 1.0

    @classmethod
    def of(cls, config: Any) -> "Steering":
        if config.profile.name == "sim":
            sim = config.sim
            return cls(sim.rudder_servo, sim.pwm_min, sim.pwm_trim, sim.pwm_max, config.vehicle.rudder_limit_deg)
        p = config.profile
        return cls(p.rc_channel, p.pwm_min, p.pwm_trim, p.pwm_max, p.full_deflection_deg, -1.0 if p.reversed else 1.0)

    def pwm_of(self, msg: Any) -> int | None:
        """The steering PWM of a SERVO_OUTPUT_RAW (servos 9-16 are its MAVLink 2 extension), or
        None when that output is unused or the message is another port's."""
        if getattr(msg, "port", 0) != 0:
            return None
        pwm = getattr(msg, f"servo{self.servo}_raw", 0)
        return pwm if pwm and pwm != 65535 else None

    def degrees(self, pwm: int) -> float:
        """The rudder angle of a PWM about trim (clamped), deg."""
        pwm = max(self.pwm_min, min(self.pwm_max, pwm))
        span = (self.pwm_max - self.pwm_trim) if pwm >= self.pwm_trim else (self.pwm_trim - self.pwm_min)
        return self.sign * (pwm - self.pwm_trim) / span * self.full_deg
