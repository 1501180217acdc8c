"""Third-party MAVLink peers on the simulator's wire: MAVSDK-Python as a ground station, MAVProxy
as a relay between the vehicle and a controller. Real processes, real UDP on 127.0.0.1."""

from __future__ import annotations

import asyncio
import math
import threading
import time
from pathlib import Path

import pytest

from auv_sil.geodesy import GeodeticOrigin
from auv_sil.mav import PWM_IGNORE, mavlink
from auv_sil.sections.sim import SimConfig
from conftest import CONFIGS, MavProxy, Proc, client, command, free_udp_port, wait_for

HEADING_NOISE_DEG = 0.5  # configs/line.yaml sensors.heading_noise_deg
POSITION_NOISE_M = 1.0  # configs/line.yaml sensors.position_noise_m
# Outliers and dropouts off: each fix is truth + N(0, 1 m) per axis and goes out at its own time.
CLEAN_FIXES = ("--set", "sensors.position_outlier_probability=0",
               "--set", "sensors.position_dropout_probability=0")


def wrap_deg(angle: float) -> float:
    return (angle + 180.0) % 360.0 - 180.0


def start_sim(tmp_path: Path, *outs: int, extra: tuple[str, ...] = ()) -> Proc:
    args = ["sim", "--config", str(CONFIGS / "line.yaml"), "--tlog", str(tmp_path / "sim.tlog")]
    for port in outs:
        args += ["--out", f"udpout:127.0.0.1:{port}"]
    return Proc([*args, *extra], cwd=tmp_path)


def vehicle_heartbeat(conn, timeout: float = 20.0):
    return wait_for(conn, "HEARTBEAT", timeout,
                    lambda m: m.get_srcSystem() == 1 and m.type == mavlink.MAV_TYPE_SUBMARINE)


class TruthRecorder(threading.Thread):
    """A pymavlink controller (sys 255) on its own endpoint: keeps the vehicle turning with RC
    override and records SIM_STATE truth by sim time, and which GLOBAL_POSITION_INT carried what.

    SIM_STATE has no time field; the simulator emits each step's ATTITUDE and SERVO_OUTPUT_RAW
    (both stamped with sim time) before that step's SIM_STATE, so the latest stamp dates it.
    """

    def __init__(self, conn, rudder_pwm: int):
        super().__init__(daemon=True)
        self.conn, self.rudder_pwm = conn, rudder_pwm
        self.truth: dict[int, tuple[float, int, int]] = {}  # sim ms -> (yaw rad, lat_e7, lon_e7)
        self.fix_time: dict[tuple[int, int], int] = {}  # GLOBAL_POSITION_INT (lat, lon) -> sim ms
        self.hdg_time: dict[int, int] = {}  # GLOBAL_POSITION_INT hdg (cdeg) -> sim ms
        self.stop_event = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            stamp_ms = None
            next_rc = 0.0
            while not self.stop_event.is_set():
                if time.monotonic() >= next_rc:
                    self.conn.mav.rc_channels_override_send(1, 1, self.rudder_pwm, *([PWM_IGNORE] * 7))
                    next_rc = time.monotonic() + 0.1
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
                if msg is None or msg.get_srcSystem() != 1:
                    continue
                kind = msg.get_type()
                if kind == "ATTITUDE":
                    stamp_ms = msg.time_boot_ms
                elif kind == "SERVO_OUTPUT_RAW":
                    stamp_ms = round(msg.time_usec / 1000)
                elif kind == "SIM_STATE" and stamp_ms is not None:
                    self.truth[stamp_ms] = (msg.yaw, msg.lat_int, msg.lon_int)
                elif kind == "GLOBAL_POSITION_INT":
                    self.fix_time[(msg.lat, msg.lon)] = msg.time_boot_ms
                    self.hdg_time[msg.hdg] = msg.time_boot_ms
        except BaseException as err:  # reported by the test
            self.error = err


async def take(agen, count: int, timeout: float) -> list:
    """Up to `count` items of a MAVSDK subscription, within `timeout` seconds."""
    items: list = []

    async def drain() -> None:
        async for item in agen:
            items.append(item)
            if len(items) >= count:
                break

    try:
        await asyncio.wait_for(drain(), timeout)
    except asyncio.TimeoutError:
        pass
    return items


async def mavsdk_ground_station(port: int) -> dict:
    from mavsdk import ComponentType, Configuration
    from mavsdk.asyncio import Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=15)
        vehicle_type = await system.vehicle_type()
        telemetry = TelemetryAsync(system)
        attitude, position, heading = await asyncio.gather(
            take(telemetry.subscribe_attitude_euler(), 40, 12.0),
            take(telemetry.subscribe_position(), 6, 12.0),
            take(telemetry.subscribe_heading(), 6, 12.0),
        )
    return {"vehicle_type": vehicle_type, "attitude": attitude, "position": position,
            "heading": heading}


def test_mavsdk_ground_station_sees_a_submarine_whose_telemetry_matches_truth(tmp_path):
    pytest.importorskip("mavsdk")
    sdk_port, ctl_port = free_udp_port(), free_udp_port()
    conn = client(ctl_port)
    sim = start_sim(tmp_path, sdk_port, ctl_port,
                    extra=("--speed", "2", "--seed", "7", "--set", "sim.start_heading_deg=-60", *CLEAN_FIXES))
    recorder = None
    try:
        vehicle_heartbeat(conn)
        assert command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
        recorder = TruthRecorder(conn, rudder_pwm=1900)  # full starboard rudder: a steady turn
        recorder.start()
        seen = asyncio.run(asyncio.wait_for(mavsdk_ground_station(sdk_port), 40))
        time.sleep(0.3)  # the truth of the last samples MAVSDK got
    finally:
        if recorder is not None:
            recorder.stop_event.set()
            recorder.join(5)
        code = sim.stop()
        conn.close()
    assert recorder.error is None, recorder.error
    assert code == 0, sim.stderr[-2000:]
    from mavsdk import Vehicle

    assert seen["vehicle_type"] == Vehicle.SUBMARINE, seen["vehicle_type"]
    origin = GeodeticOrigin(SimConfig.origin_lat_deg, SimConfig.origin_lon_deg)
    truth = recorder.truth
    yaws = [math.degrees(t[0]) for t in truth.values()]
    assert max(yaws) - min(yaws) > 10, "the vehicle did not turn: the comparison would be weak"

    # Attitude: stamped with sim time, so compare with truth at exactly that time.
    errors = [wrap_deg(a.yaw_deg - math.degrees(truth[a.timestamp_us // 1000][0]))
              for a in seen["attitude"] if a.timestamp_us // 1000 in truth]
    assert len(errors) >= 20, f"only {len(errors)} of {len(seen['attitude'])} attitudes dated"
    assert max(abs(e) for e in errors) < 6 * HEADING_NOISE_DEG, errors
    assert sum(abs(e) for e in errors) / len(errors) < 2 * HEADING_NOISE_DEG, errors

    # Position: dated through the GLOBAL_POSITION_INT that carried it, then compared with truth.
    distances = []
    for p in seen["position"]:
        key = (round(p.latitude_deg * 1e7), round(p.longitude_deg * 1e7))
        t_ms = recorder.fix_time.get(key)
        if t_ms is None or t_ms not in truth:
            continue
        n, e = origin.from_degE7(*key)
        tn, te = origin.from_degE7(truth[t_ms][1], truth[t_ms][2])
        distances.append(math.hypot(n - tn, e - te))
    assert len(distances) >= 3, f"only {len(distances)} of {len(seen['position'])} positions dated"
    assert max(distances) < 5 * POSITION_NOISE_M, distances  # 1 m per axis: P(r > 5 m) ~ 4e-6

    # Heading (GLOBAL_POSITION_INT.hdg): the AHRS heading at the time of that message.
    heading_errors = []
    for h in seen["heading"]:
        t_ms = recorder.hdg_time.get(round(h.heading_deg * 100) % 36000)
        if t_ms is not None and t_ms in truth:
            heading_errors.append(wrap_deg(h.heading_deg - math.degrees(truth[t_ms][0])))
    assert len(heading_errors) >= 3, f"only {len(heading_errors)} of {len(seen['heading'])} headings dated"
    assert max(abs(e) for e in heading_errors) < 6 * HEADING_NOISE_DEG, heading_errors


def drive(conn, seconds: float, rc_pwm: int | None = None) -> tuple[float, int]:
    """(last SIM_STATE yaw, highest rudder servo PWM) within `seconds`, sending RC override at
    10 Hz on channel 1 if rc_pwm."""
    deadline = time.monotonic() + seconds
    next_rc = 0.0
    last, servo = None, 0
    while time.monotonic() < deadline:
        if rc_pwm is not None and time.monotonic() >= next_rc:
            conn.mav.rc_channels_override_send(1, 1, rc_pwm, *([PWM_IGNORE] * 7))
            next_rc = time.monotonic() + 0.1
        msg = conn.recv_match(type=["SIM_STATE", "SERVO_OUTPUT_RAW"], blocking=True, timeout=0.05)
        if msg is None:
            continue
        if msg.get_type() == "SIM_STATE":
            last = msg.yaw
        else:
            servo = max(servo, msg.servo1_raw)
    assert last is not None, "no SIM_STATE"
    return last, servo


def test_mavproxy_relays_between_the_simulator_and_a_controller_that_steers_through_it(tmp_path):
    vehicle_port, client_port = free_udp_port(), free_udp_port()
    mavproxy = MavProxy(tmp_path / "mavproxy", vehicle_port, client_port)
    conn = client(client_port)
    sim = None
    try:
        sim = start_sim(tmp_path, vehicle_port, extra=("--speed", "5"))
        hb = vehicle_heartbeat(conn)
        assert hb.type == mavlink.MAV_TYPE_SUBMARINE
        ack = command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert (ack.target_system, ack.target_component) == (255, 191)  # routed back to us
        yaw0, servo0 = drive(conn, 0.3)
        assert servo0 < 1550  # armed, no setpoint yet: rudder neutral
        yaw1, servo1 = drive(conn, 1.0, rc_pwm=1900)  # full starboard rudder for ~5 s of sim time
        assert servo1 > 1850, servo1
        turned = math.degrees(math.remainder(yaw1 - yaw0, math.tau))
        assert turned > 10, (yaw0, yaw1)
    finally:
        code = sim.stop() if sim is not None else None
        conn.close()
        out = mavproxy.stop()
    assert code == 0, sim.stderr[-2000:]
    assert "Detected vehicle 1:1" in out, out[-2000:]
