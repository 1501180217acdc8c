"""Firmware in the loop, the protocol: vehicle_sim as ArduPilot SITL's JSON physics backend.

Frames are built here from ArduPilot's spec (libraries/SITL/examples/JSON/readme.md), not with
the module's own encoder: uint16 magic, uint16 frame_rate, uint32 frame_count, uint16 pwm[16|32],
little-endian. The server runs on a real UDP socket on 127.0.0.1 and answers the sender.
"""

from __future__ import annotations

import json
import math
import socket
import struct
import subprocess
import sys
import threading

import pytest
from hypothesis import given, strategies as st

from auv_sil.config import load_config
from conftest import Proc, free_udp_port
from vehicle_sim.ardupilot_json import GRAVITY, JsonPhysics, JsonPhysicsServer, state_line

MAGIC_16, MAGIC_32 = 18458, 29569
TRIM = 1500


def frame(count: int, steering: int = TRIM, throttle: int = TRIM, rate: int = 1200, channels: int = 16,
          magic: int | None = None) -> bytes:
    """A servo frame per the spec: steering on servo 1, throttle on servo 3 (ArduRover)."""
    pwm = [TRIM] * channels
    pwm[0], pwm[2] = steering, throttle
    magic = magic if magic is not None else (MAGIC_16 if channels == 16 else MAGIC_32)
    return struct.pack(f"<HHI{channels}H", magic, rate, count, *pwm)


class Running:
    """The server on an ephemeral port in a thread, and a client socket talking to it."""

    def __init__(self, overrides: list[str] | None = None):
        self.server = JsonPhysicsServer(load_config(None, overrides or []), ("127.0.0.1", 0))
        self.address = self.server.sock.getsockname()
        self.result: dict | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        self.client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.client.settimeout(5.0)

    def _run(self) -> None:
        self.result = self.server.run()

    def send(self, data: bytes) -> None:
        self.client.sendto(data, self.address)

    def exchange(self, data: bytes) -> dict:
        """Send one frame, return the parsed state line (checking its framing)."""
        self.send(data)
        reply, sender = self.client.recvfrom(65536)
        assert sender == self.address
        assert reply.startswith(b"\n") and reply.endswith(b"\n"), reply
        text = reply.strip(b"\n")
        assert b" " not in text and b"\n" not in text, "the firmware's parser needs compact JSON on one line"
        return json.loads(text)

    def finish(self) -> dict:
        self.server.stop()
        self.thread.join(10)
        self.client.close()
        assert self.result is not None
        return self.result


@pytest.fixture
def running():
    run = Running()
    yield run
    if run.result is None:
        run.finish()


def test_first_frame_is_answered_with_a_still_vehicle_and_gravity(running):
    state = running.exchange(frame(0))
    assert state["timestamp"] == pytest.approx(1 / 1200)
    assert state["position"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert state["velocity"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert state["attitude"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert state["imu"]["accel_body"] == pytest.approx([0.0, 0.0, -9.80665], abs=1e-9)
    assert abs(state["imu"]["gyro"][2]) < math.radians(1.0)  # our gyro: bias + noise only
    summary = running.finish()
    assert (summary["frames"], summary["steps"], summary["channels"], summary["frame_rate_hz"]) == (1, 1, 16, 1200)


def test_a_repeated_frame_gets_the_same_state_without_stepping(running):
    first = running.exchange(frame(0, throttle=2000))
    again = running.exchange(frame(0, throttle=2000))
    assert again == first
    later = running.exchange(frame(1, throttle=2000))
    assert later["timestamp"] == pytest.approx(2 / 1200)
    summary = running.finish()
    assert (summary["frames"], summary["steps"], summary["repeats"]) == (3, 2, 1)


def test_a_gap_in_frame_count_steps_once_by_the_frames_dt_and_is_counted(running):
    running.exchange(frame(0))
    running.exchange(frame(1))
    state = running.exchange(frame(7))
    assert state["timestamp"] == pytest.approx(3 / 1200)  # one step per frame received
    summary = running.finish()
    assert (summary["steps"], summary["gaps"], summary["lost_frames"]) == (3, 1, 5)


def test_frame_count_going_back_is_a_reboot_that_resets_the_vehicle(running):
    for count in range(600):  # 0.5 s at full throttle: the vehicle moves
        state = running.exchange(frame(count, throttle=2000, steering=1800))
    assert state["velocity"][0] > 0.01 and state["timestamp"] == pytest.approx(0.5)
    state = running.exchange(frame(0))
    assert state["timestamp"] == pytest.approx(1 / 1200)  # the clock restarts with the firmware
    assert state["position"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)
    assert state["velocity"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)
    summary = running.finish()
    assert (summary["resets"], summary["steps"]) == (1, 601)


def test_32_channel_frames_drive_a_servo_above_16():
    run = Running(["firmware_json.throttle_channel=20"])
    pwm = [TRIM] * 32
    pwm[19] = 2000
    for count in range(240):
        state = run.exchange(struct.pack("<HHI32H", MAGIC_32, 1200, count, *pwm))
    assert state["velocity"][0] > 0.0  # servo 20 is the throttle
    summary = run.finish()
    assert (summary["channels"], summary["steps"]) == (32, 240)


def test_malformed_datagrams_are_counted_by_kind_and_never_stop_the_server(running):
    good = frame(0)
    bad = {
        "bad_magic": [struct.pack("<HHI16H", 12345, 1200, 0, *[TRIM] * 16), b"\xff" * 40, b"{}\n"],
        "truncated": [b"", b"\x1a", good[:8], good[:-1], frame(0, channels=32)[:-2],
                      struct.pack("<HHI16H", MAGIC_32, 1200, 0, *[TRIM] * 16)],  # 32-channel magic
        "wrong_size": [good + b"\x00", struct.pack("<HHI32H", MAGIC_16, 1200, 0, *[TRIM] * 32)],
        "bad_frame_rate": [frame(0, rate=0)],
    }
    for datagrams in bad.values():
        for data in datagrams:
            running.send(data)
    state = running.exchange(good)  # answered in order after all of them: the server is alive
    assert state["timestamp"] == pytest.approx(1 / 1200)
    summary = running.finish()
    assert summary["bad_frames"] == {kind: len(datagrams) for kind, datagrams in bad.items()}
    assert (summary["frames"], summary["steps"]) == (1, 1)


def test_a_flood_of_frames_steps_once_per_new_count_and_counts_every_bad_one(running):
    steps = repeats = bad = 0
    count = 0
    answers = 0
    for i in range(10_000):  # in bursts of 40 (what a socket buffer surely holds), then the answers
        if i % 7 == 3:
            running.send(b"\x00" * (i % 50))  # short junk: truncated or bad magic
            bad += 1
        if i % 5 == 4:  # the firmware's resend of the frame it sent last
            running.send(frame(count - 1, throttle=1900))
            repeats += 1
        else:
            running.send(frame(count, throttle=1900))
            count += 1
            steps += 1
        answers += 1
        if i % 40 == 39 or i == 9_999:
            for _ in range(answers):
                last = running.client.recv(65536)
            answers = 0
    assert json.loads(last)["timestamp"] == pytest.approx(steps / 1200)
    summary = running.finish()
    assert (summary["steps"], summary["repeats"], summary["gaps"], summary["resets"]) == (steps, repeats, 0, 0)
    assert sum(summary["bad_frames"].values()) == bad


# ------------------------------------------------------------------ servos -> actuators


def drive(physics: JsonPhysics, seconds: float, steering: int = TRIM, throttle: int = TRIM, rate: int = 50) -> dict:
    """Step the protocol object directly (no socket) for `seconds` of firmware time."""
    start = physics.last_count + 1 if physics.last_count is not None else 0
    for count in range(start, start + round(seconds * rate)):
        reply = physics.handle(frame(count, steering, throttle, rate=rate))
    return json.loads(reply)


def speed_of(state: dict) -> float:
    return math.hypot(state["velocity"][0], state["velocity"][1])


def test_throttle_at_trim_keeps_the_vehicle_still():
    physics = JsonPhysics(load_config(None, []))
    state = drive(physics, 5.0, steering=1800)
    assert speed_of(state) < 1e-9 and state["position"][:2] == pytest.approx([0, 0], abs=1e-9)


def test_throttle_spins_the_propeller_up_through_its_lag_to_the_speed_its_rpm_gives():
    config = load_config(None, [])
    physics = JsonPhysics(config)
    # 1500 of 2000 rpm (cruise rpm) is 3/4 of the way from trim to max: 1875 us.
    after_1s = speed_of(drive(physics, 1.0, throttle=1875))
    assert physics.world.vehicle.shaft_rpm == pytest.approx(1500 * (1 - math.exp(-1.0)), rel=0.02)
    settled = speed_of(drive(physics, 25.0, throttle=1875))
    assert 0.0 < after_1s < 0.5 * settled
    assert settled == pytest.approx(config.vehicle.cruise_speed, rel=0.02)
    state = drive(physics, 1.0, throttle=1875)
    assert state["imu"]["accel_body"][0] == pytest.approx(0.0, abs=0.01)  # steady: no surge acceleration
    faster = speed_of(drive(physics, 25.0, throttle=2000))
    assert faster == pytest.approx(config.vehicle.cruise_speed * 2000 / 1500, rel=0.1)  # thrust ~ n|n|
    astern = drive(physics, 25.0, throttle=1000)
    heading = astern["attitude"][2]
    assert astern["velocity"][0] * math.cos(heading) + astern["velocity"][1] * math.sin(heading) < -0.5


def test_speeding_up_reads_as_forward_acceleration_on_the_imu():
    physics = JsonPhysics(load_config(None, []))
    state = drive(physics, 2.0, throttle=2000)
    ax, ay, az = state["imu"]["accel_body"]
    assert ax > 0.05 and abs(ay) < 1e-6 and az == pytest.approx(-9.80665)


@pytest.mark.parametrize("steering, sign", [(1800, 1), (1200, -1)])
def test_steering_pwm_above_trim_turns_to_starboard(steering, sign):
    physics = JsonPhysics(load_config(None, []))
    drive(physics, 20.0, throttle=1875)  # up to speed on a straight run
    state = drive(physics, 5.0, steering=steering, throttle=1875)
    assert sign * state["imu"]["gyro"][2] > math.radians(2)
    assert sign * state["attitude"][2] > math.radians(10)
    assert physics.rudder_rad == pytest.approx(sign * 0.6 * math.radians(20))  # 300 of 500 us x 20 deg
    # centripetal acceleration points into the turn (body y: + starboard)
    assert sign * state["imu"]["accel_body"][1] > 0.0


def test_the_current_carries_the_vehicle_it_does_not_drive():
    physics = JsonPhysics(load_config(None, ["current.speed=0.3", "current.direction_deg=90"]))
    state = drive(physics, 30.0)
    assert state["velocity"][1] == pytest.approx(0.3, abs=0.02)  # drifting east with the water
    assert state["attitude"][2] == pytest.approx(0.0, abs=1e-3)


# ------------------------------------------------------------------ the command line


def test_cli_serves_frames_and_prints_its_summary(tmp_path):
    port = free_udp_port()
    proc = Proc(["sim", "--ardupilot-json", f"127.0.0.1:{port}", "--max-steps", "3"], tmp_path)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.settimeout(0.5)
    replies = 0
    try:
        for _ in range(100):  # until it is up: the first frames may arrive before it binds
            client.sendto(b"junk", ("127.0.0.1", port))  # counted before the frame after it
            client.sendto(frame(replies), ("127.0.0.1", port))
            try:
                client.recv(65536)
                replies += 1
            except socket.timeout:
                continue
            if replies == 3:
                break
    finally:
        client.close()
    assert proc.proc.wait(timeout=20) == 0
    proc.stop()
    summary = proc.summary()
    assert summary["mode"] == "ardupilot-json" and summary["steps"] == 3
    assert summary["bad_frames"]["bad_magic"] >= 3


@pytest.mark.parametrize("argv, words", [
    (["--ardupilot-json", "nonsense"], "expected HOST:PORT"),
    (["--ardupilot-json", "127.0.0.1:99999"], "port must be"),
    (["--ardupilot-json", "no-such-host.invalid:9002"], "cannot listen there"),
    (["--ardupilot-json", "127.0.0.1:9002", "--lockstep"], "drop --lockstep"),
])
def test_cli_refuses_a_bad_address_in_one_line(argv, words, tmp_path):
    result = subprocess.run([sys.executable, "-m", "auv_sil", "sim", *argv], cwd=tmp_path,
                            capture_output=True, text=True, timeout=180)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in result.stderr, result.stderr


# ------------------------------------------------------------------ the dynamics it needs


def make_vehicle():
    from vehicle_sim.dynamics import Vehicle

    vehicle = Vehicle(load_config(None, []).vehicle)
    vehicle.reset(0.0, 0.0, 0.0, 1.5)
    return vehicle


def test_a_shaft_held_at_cruise_rpm_is_exactly_the_constant_propeller():
    driven, constant = make_vehicle(), make_vehicle()
    for _ in range(200):
        driven.advance(0.1, 0.1, (0.1, 0.2), shaft_command_rpm=1500.0)
        constant.advance(0.1, 0.1, (0.1, 0.2))
    assert driven.state == constant.state


def test_firmware_frames_integrate_their_exact_duration():
    frames, steps = make_vehicle(), make_vehicle()
    for _ in range(1200):
        frames.advance(1 / 1200, 0.2, (0.0, 0.0), exact=True)
    steps.advance(1.0, 0.2, (0.0, 0.0))
    assert frames.state.north == pytest.approx(steps.state.north, abs=1e-3)
    assert frames.state.heading == pytest.approx(steps.state.heading, abs=1e-3)
    lone = make_vehicle()
    lone.advance(1 / 1200, 0.2, (0.0, 0.0))  # the control-step clock: under half a step is no step
    assert lone.state.north == 0.0


def _fake_binary(tmp_path):
    binary = tmp_path / "ardurover"
    binary.write_text("#!/bin/sh\nexit 0\n")
    binary.chmod(0o755)
    return binary


@pytest.mark.parametrize("argv, words", [
    (["--firmware", "/no/such/ardurover"], "not an executable file"),
    (["--firmware", "{bin}", "--firmware-defaults", "/no/such/rover.parm"], "no such parameter file"),
    (["--firmware", "{bin}"], "no such parameter file"),  # no ArduPilot tree around the binary
    (["--firmware", "{bin}", "--lockstep"], "the firmware is the clock"),
])
def test_up_refuses_a_bad_firmware_in_one_line(argv, words, tmp_path):
    binary = _fake_binary(tmp_path)
    argv = [a.format(bin=binary) for a in argv]
    result = subprocess.run([sys.executable, "-m", "auv_sil", "up", *argv, "--run-dir", str(tmp_path / "run")],
                            cwd=tmp_path, capture_output=True, text=True, timeout=180)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in result.stderr, result.stderr


finite = st.floats(allow_nan=False, allow_infinity=False)


@given(st.tuples(finite, finite, finite, finite, st.tuples(finite, finite), finite, st.tuples(finite, finite)))
def test_the_state_line_is_exactly_the_compact_json_of_the_state(args):
    t, north, east, heading, velocity, yaw_rate, accel = args
    state = {"timestamp": t, "imu": {"gyro": [0.0, 0.0, yaw_rate], "accel_body": [*accel, -GRAVITY]},
             "position": [north, east, 0.0], "attitude": [0.0, 0.0, heading], "velocity": [*velocity, 0.0]}
    assert state_line(*args) == b"\n" + json.dumps(state, separators=(",", ":")).encode() + b"\n"
