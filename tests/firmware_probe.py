"""Real ArduRover flying the simulated REMUS through `auv-sil sim --ardupilot-json`.

Run it only inside a private network namespace (the firmware serves MAVLink on every interface):
    unshare -n python tests/firmware_probe.py --ardupilot TREE --workdir DIR
It brings `lo` up, starts the physics and the firmware (bounded by `timeout`), connects to the
firmware's MAVLink port as the ground station (sysid 255), waits until it is ready, arms, holds
RC3 throttle and RC1 steering overrides, and prints one JSON line: what booted, how far and which
way the vehicle went by the firmware's own position, and the physics' summary.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from auv_sil_cli.launcher import Firmware, Stack, last_json  # noqa: E402

READY_TEXT = "is using GPS"  # the EKF has a position (after "ArduPilot Ready", "EKF3 IMU0 initialised")


def connect(deadline: float):
    while time.monotonic() < deadline:
        try:
            conn = mavutil.mavlink_connection("tcp:127.0.0.1:5760", source_system=255, source_component=190,
                                              dialect="ardupilotmega", autoreconnect=False)
            if conn.wait_heartbeat(timeout=5):
                return conn
        except OSError:
            pass
        time.sleep(0.5)
    raise SystemExit("no heartbeat from the firmware on tcp:127.0.0.1:5760")


def pump(conn, seen: dict, texts: list, seconds: float, rc: tuple[int, int] | None = None) -> None:
    """Read messages for `seconds` (wall); keep the latest of each type and every STATUSTEXT;
    resend the RC override (ch1, ch3) at ~10 Hz and a GCS heartbeat at 1 Hz."""
    end = time.monotonic() + seconds
    next_rc = next_hb = 0.0
    while time.monotonic() < end:
        now = time.monotonic()
        if now >= next_hb:
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            next_hb = now + 1.0
        if rc is not None and now >= next_rc:
            steering, throttle = rc
            conn.mav.rc_channels_override_send(conn.target_system, conn.target_component,
                                               steering, 65535, throttle, *([65535] * 5))
            next_rc = now + 0.1
        msg = conn.recv_match(blocking=True, timeout=0.05)
        if msg is None:
            continue
        kind = msg.get_type()
        seen[kind] = msg
        if kind == "STATUSTEXT":
            texts.append(msg.text)


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--ardupilot", required=True, help="ArduPilot tree with build/sitl/bin/ardurover")
    p.add_argument("--workdir", required=True)
    p.add_argument("--speedup", type=float, default=1.0)
    p.add_argument("--ready-timeout", type=float, default=120.0, help="wall s to wait for EKF/ready")
    p.add_argument("--drive-s", type=float, default=20.0, help="wall s of overrides")
    p.add_argument("--steering", type=int, default=1700)
    p.add_argument("--throttle", type=int, default=1900)
    p.add_argument("--lua", metavar="SCRIPT", help="an `auv-sil export --lua` script for the firmware's scripts/ "
                   "(scripting on: SCR_ENABLE 1 and the heap and instruction budget its header asks for)")
    args = p.parse_args()
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    tree, work = Path(args.ardupilot), Path(args.workdir)
    (work / "firmware").mkdir(parents=True, exist_ok=True)
    defaults = ",".join(str(tree / "Tools/autotest/default_params" / f) for f in ("rover.parm", "motorboat.parm"))
    if args.lua:  # the policy inside the autopilot: its script in scripts/ of the firmware's directory
        (work / "firmware" / "scripts").mkdir(exist_ok=True)
        (work / "firmware" / "scripts" / "policy.lua").write_text(Path(args.lua).read_text())
        (work / "scripting.parm").write_text("SCR_ENABLE 1\nSCR_HEAP_SIZE 300000\nSCR_VM_I_COUNT 60000\n")
        defaults += f",{work / 'scripting.parm'}"
    firmware = Firmware(tree / "build/sitl/bin/ardurover", defaults, args.ready_timeout + args.drive_s + 60)
    stack = Stack(work)  # logs in work/logs; stopped by pid: SIGINT, then kill
    sim = stack.start("sim", ["sim", "--ardupilot-json", firmware.json_address])
    stack.wait_healthy(sim, "ArduPilot JSON physics up")
    fw = stack.start_command("firmware", firmware.command(args.speedup, work / "firmware"), cwd=work / "firmware")
    result: dict = {"speedup": args.speedup}
    seen: dict = {}
    texts: list[str] = []
    try:
        started = time.monotonic()
        conn = connect(started + 30)  # the firmware boots once a client is on its port
        conn.mav.request_data_stream_send(conn.target_system, conn.target_component,
                                          mavutil.mavlink.MAV_DATA_STREAM_ALL, 10, 1)
        while time.monotonic() - started < args.ready_timeout:
            pump(conn, seen, texts, 1.0)
            if any(READY_TEXT in t for t in texts) and "LOCAL_POSITION_NED" in seen:
                break
        result["ready_wall_s"] = round(time.monotonic() - started, 1)
        result["boot_ms"] = getattr(seen.get("SYSTEM_TIME"), "time_boot_ms", None)
        pump(conn, seen, texts, 2.0, rc=(1500, 1500))  # neutral throttle first: arming needs it
        armed = False
        for _ in range(60):  # the IMU consistency checks must pass for 10 s after boot
            conn.mav.command_long_send(conn.target_system, conn.target_component,
                                       mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            pump(conn, seen, texts, 1.0, rc=(1500, 1500))
            hb = seen.get("HEARTBEAT")
            if hb is not None and hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                armed = True
                break
        result["armed"] = armed
        start_pos = seen.get("LOCAL_POSITION_NED")
        start_att = seen.get("ATTITUDE")
        yaw_rates, servo1, track = [], [], []
        end = time.monotonic() + args.drive_s
        while time.monotonic() < end:
            pump(conn, seen, texts, 0.5, rc=(args.steering, args.throttle))
            if "ATTITUDE" in seen:
                yaw_rates.append(seen["ATTITUDE"].yawspeed)
            if "SERVO_OUTPUT_RAW" in seen:
                servo1.append(seen["SERVO_OUTPUT_RAW"].servo1_raw)
            if "LOCAL_POSITION_NED" in seen:
                track.append((round(seen["LOCAL_POSITION_NED"].x, 2), round(seen["LOCAL_POSITION_NED"].y, 2)))
        result["servo1_us_seen"] = sorted(set(servo1))
        result["track_ne_m"] = track
        end_pos = seen.get("LOCAL_POSITION_NED")
        if start_pos is not None and end_pos is not None:
            result["moved_m"] = round(math.hypot(end_pos.x - start_pos.x, end_pos.y - start_pos.y), 2)
            result["end_speed_m_s"] = round(math.hypot(end_pos.vx, end_pos.vy), 3)
        if start_att is not None and "ATTITUDE" in seen:
            result["yaw_change_deg"] = round(math.degrees(seen["ATTITUDE"].yaw - start_att.yaw), 1)
        result["mean_yaw_rate_deg_s"] = round(math.degrees(sum(yaw_rates) / len(yaw_rates)), 2) if yaw_rates else None
        servo = seen.get("SERVO_OUTPUT_RAW")
        result["servo1_3_us"] = [servo.servo1_raw, servo.servo3_raw] if servo else None
        pump(conn, seen, texts, 1.0, rc=(1500, 1500))
        conn.mav.command_long_send(conn.target_system, conn.target_component,
                                   mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        pump(conn, seen, texts, 1.0, rc=(0, 0))
        result["boot_ms_end"] = getattr(seen.get("SYSTEM_TIME"), "time_boot_ms", None)
        result["wall_s"] = round(time.monotonic() - started, 1)
    finally:
        stack.stop()
        result["json_received"] = "JSON received:" in fw.log_text()
        result["statustexts"] = texts[-40:]
        result["sim"] = last_json(sim.log_text())
        print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
