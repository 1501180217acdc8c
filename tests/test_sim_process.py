"""The simulator process over real UDP MAVLink, driven by plain pymavlink clients."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import pytest

from auv_sil.mav import MAV_CMD_SIM_RESET, MAV_CMD_SIM_STEP, mavlink
from conftest import REPO, command, free_udp_port, wait_for

STREAMS = ["ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW",
           "SYS_STATUS", "SYSTEM_TIME", "SIM_STATE"]


def collect(conn, seconds: float) -> dict[str, list]:
    seen: dict[str, list] = {}
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        msg = conn.recv_match(blocking=True, timeout=0.1)
        if msg is not None:
            seen.setdefault(msg.get_type(), []).append(msg)
    return seen


def yaw_after(conn, seconds: float) -> float:
    deadline = time.monotonic() + seconds
    last = None
    while time.monotonic() < deadline:
        msg = conn.recv_match(type="SIM_STATE", blocking=True, timeout=0.2)
        if msg is not None:
            last = msg.yaw
    assert last is not None
    return last


def test_vehicle_announces_itself_as_submarine_and_streams_telemetry(sim_factory):
    sim = sim_factory("--speed", "5")
    assert sim.heartbeat.type == mavlink.MAV_TYPE_SUBMARINE
    assert sim.heartbeat.get_srcSystem() == 1
    seen = collect(sim.conn, 3.0)
    for name in STREAMS:
        assert name in seen, f"{name} not streamed; got {sorted(seen)}"
    assert len(seen["ATTITUDE"]) > len(seen["GLOBAL_POSITION_INT"])  # 10 Hz vs 1 Hz by default


def test_rc_override_steers_only_when_armed(sim_factory):
    sim = sim_factory("--speed", "5")
    conn = sim.conn
    yaw0 = yaw_after(conn, 0.3)
    for _ in range(10):  # disarmed: the rudder must not move
        conn.mav.rc_channels_override_send(1, 1, 1900, *([65535] * 7))
        time.sleep(0.05)
    assert abs(yaw_after(conn, 0.5) - yaw0) < math.radians(2)
    ack = command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    for _ in range(20):  # full right rudder: heading increases (starboard turn)
        conn.mav.rc_channels_override_send(1, 1, 1900, *([65535] * 7))
        time.sleep(0.05)
    wait_for(conn, "SERVO_OUTPUT_RAW", 5, lambda m: m.servo1_raw > 1850)
    assert yaw_after(conn, 0.3) - yaw0 > math.radians(10)


@pytest.mark.parametrize("how", ["do_set_servo", "manual_control", "do_set_actuator"])
def test_every_setpoint_kind_turns_to_port_with_negative_rudder(sim_factory, how):
    sim = sim_factory("--speed", "5")
    conn = sim.conn
    command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    yaw0 = yaw_after(conn, 0.3)
    for _ in range(8):
        if how == "do_set_servo":
            ack = command(conn, mavlink.MAV_CMD_DO_SET_SERVO, 1, 1100)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        elif how == "do_set_actuator":
            ack = command(conn, mavlink.MAV_CMD_DO_SET_ACTUATOR, -1, math.nan, math.nan, math.nan, math.nan, math.nan, 0)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        else:
            conn.mav.manual_control_send(1, 0, 0, 500, -1000, 0)
        time.sleep(0.1)
    assert yaw_after(conn, 0.3) - yaw0 < -math.radians(5)


def test_setpoints_from_a_foreign_system_id_are_ignored_and_counted(sim_factory):
    sim = sim_factory("--speed", "5", system_id=42)
    conn = sim.conn
    ack = command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    yaw0 = yaw_after(conn, 0.3)
    for _ in range(10):
        conn.mav.rc_channels_override_send(1, 1, 1900, *([65535] * 7))
        time.sleep(0.05)
    assert abs(yaw_after(conn, 0.3) - yaw0) < math.radians(2)
    assert wait_for(conn, "SYS_STATUS", 5, lambda m: m.errors_count2 >= 11)
    conn.mav.rc_channels_override_send(1, 1, 1900, *([65535] * 7))
    text = wait_for(conn, "STATUSTEXT", 5, lambda m: "foreign_sender" in m.text)
    assert "foreign_sender" in text.text


def test_failsafe_centres_the_rudder_when_setpoints_stop(sim_factory):
    sim = sim_factory("--speed", "4", "--set", "sim.failsafe_timeout_s=1.0")
    conn = sim.conn
    command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    conn.mav.rc_channels_override_send(1, 1, 1900, *([65535] * 7))
    wait_for(conn, "SERVO_OUTPUT_RAW", 5, lambda m: m.servo1_raw > 1800)
    text = wait_for(conn, "STATUSTEXT", 10, lambda m: "FAILSAFE" in m.text)
    assert text.severity == mavlink.MAV_SEVERITY_CRITICAL
    wait_for(conn, "SERVO_OUTPUT_RAW", 5, lambda m: abs(m.servo1_raw - 1500) < 10)
    conn.mav.rc_channels_override_send(1, 1, 1900, *([65535] * 7))
    wait_for(conn, "STATUSTEXT", 5, lambda m: "cleared" in m.text)


def test_garbage_and_unknown_commands_are_refused_and_the_vehicle_keeps_running(sim_factory):
    sim = sim_factory("--speed", "5")
    conn = sim.conn
    for junk in (b"\x00" * 10, b"\xfd\x09garbage-not-mavlink", b"\xfe" * 300, bytes(range(256))):
        conn.port.sendto(junk, next(iter(conn.clients)))
    ack = command(conn, 9999)  # no such command
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    ack = command(conn, mavlink.MAV_CMD_DO_SET_SERVO, 1, math.nan)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    ack = command(conn, mavlink.MAV_CMD_DO_SET_SERVO, 7, 1500)  # not the rudder output
    assert ack.result == mavlink.MAV_RESULT_DENIED
    text = wait_for(conn, "STATUSTEXT", 5, lambda m: "bad_datagram" in m.text)
    assert "bad_datagram" in text.text
    status = wait_for(conn, "SYS_STATUS", 5, lambda m: m.errors_count1 > 0)
    assert status.errors_count2 > 0
    wait_for(conn, "HEARTBEAT", 3)
    assert sim.close() == 0


def test_set_message_interval_changes_a_stream_rate(sim_factory):
    sim = sim_factory("--speed", "1")
    conn = sim.conn
    ack = command(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 1e5)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    fast = len(collect(conn, 2.0).get("SYSTEM_TIME", []))
    command(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, -1)
    time.sleep(0.3)
    off = len(collect(conn, 1.5).get("SYSTEM_TIME", []))
    assert fast >= 12 and off == 0


def test_reset_is_refused_while_armed_in_real_time_unless_forced(sim_factory):
    sim = sim_factory("--speed", "5")
    conn = sim.conn
    ack = command(conn, MAV_CMD_SIM_RESET, 50, -20, 90, 1.5, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    state = wait_for(conn, "SIM_STATE", 5)
    assert abs(state.yaw - math.pi / 2) < 0.2
    command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert command(conn, MAV_CMD_SIM_RESET, 0, 0, 0, 1.5, 2).result == mavlink.MAV_RESULT_DENIED
    assert command(conn, MAV_CMD_SIM_RESET, 0, 0, 0, 1.5, 3, 1).result == mavlink.MAV_RESULT_ACCEPTED


def lockstep_run(conn, rudders: list[float], duplicate_every: int = 0, resend_every: int = 0) -> list:
    """Drive a lockstep sim with explicit frames; returns the SIM_STATE per step."""
    ack = command(conn, MAV_CMD_SIM_STEP, -1, math.nan)
    frame = ack.result_param2
    command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    states = []
    for i, rudder in enumerate(rudders):
        frame += 1
        sends = 1 + (duplicate_every and i % duplicate_every == 0) + (resend_every and i % resend_every == 0)
        for _ in range(sends):
            conn.mav.command_long_send(1, 1, MAV_CMD_SIM_STEP, 0, frame, rudder, 0, 0, 0, 0, 0)
        state = None
        acks = 0
        while acks < sends:
            msg = conn.recv_match(type=["SIM_STATE", "COMMAND_ACK"], blocking=True, timeout=2)
            assert msg is not None, f"no answer to frame {frame}"
            if msg.get_type() == "SIM_STATE":
                state = state or (msg.lat_int, msg.lon_int, msg.yaw)
            elif msg.command == MAV_CMD_SIM_STEP:
                assert msg.result_param2 == frame, "the simulator stepped twice or skipped"
                acks += 1
        states.append(state)
    return states


def test_lockstep_steps_exactly_once_per_frame_and_is_reproducible(sim_factory):
    rudders = [math.sin(i / 7) for i in range(120)]
    clean = lockstep_run(sim_factory("--lockstep", "--seed", "3").conn, rudders)
    messy = lockstep_run(sim_factory("--lockstep", "--seed", "3").conn, rudders,
                         duplicate_every=3, resend_every=5)
    assert clean == messy
    other_seed = lockstep_run(sim_factory("--lockstep", "--seed", "4").conn, rudders)
    assert [s[2] for s in other_seed] == [s[2] for s in clean]  # truth ignores sensor noise seed


def test_lockstep_refuses_frames_that_skip_ahead(sim_factory):
    conn = sim_factory("--lockstep").conn
    frame = command(conn, MAV_CMD_SIM_STEP, -1, math.nan).result_param2
    ack = command(conn, MAV_CMD_SIM_STEP, frame + 5, 0)
    assert ack.result == mavlink.MAV_RESULT_DENIED and ack.result_param2 == frame


def test_sim_tlog_is_readable_by_mavlogdump(sim_factory, tmp_path):
    sim = sim_factory("--speed", "5")
    collect(sim.conn, 1.5)
    assert sim.close() == 0
    summary = sim.proc.summary()
    assert summary["command"] == "sim" and summary["steps"] > 0
    out = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "HEARTBEAT,ATTITUDE",
                          str(sim.tlog)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "HEARTBEAT" in out.stdout and "ATTITUDE" in out.stdout


def test_a_tlog_path_with_quotes_and_colons_is_taken_as_it_is(tmp_path):
    """--tlog reaches the config as a string whatever it holds (it used to be pasted into YAML
    between single quotes, so a quote in the path broke the command)."""
    tlog = tmp_path / "it's \"here\": now.tlog"
    done = subprocess.run([sys.executable, "-m", "auv_sil", "sim", "--config", str(REPO / "configs" / "line.yaml"),
                           "--speed", "20", "--max-steps", "20", "--out", f"udpout:127.0.0.1:{free_udp_port()}",
                           "--tlog", str(tlog)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(done.stdout.strip().splitlines()[-1])["tlog"] == str(tlog)
    assert tlog.stat().st_size > 0
