"""The bridge against the simulator as a real subprocess over UDP MAVLink (issue 3).

Each rudder profile in real time, the safety limits and geofence, link loss, bad config on the
command line, and `auv-sil follow` on the line and the sinusoid in lockstep and in real time.
Nothing here asserts on timing: wall-clock deadlines only bound how long a test may wait.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import pytest

from auv_sil.config import load_config
from auv_sil.mav import MAV_CMD_SIM_STEP
from autopilot_bridge.bridge import Bridge
from autopilot_bridge.geometry import wrap_angle
from autopilot_bridge.link import LinkError
from autopilot_bridge.safety import SafetyGuard
from auv_sil.sections.safety import SafetyConfig
from conftest import CONFIGS, REPO, Proc, free_udp_port

LINE = CONFIGS / "line.yaml"
TRIM, FULL = 1500, 400  # sim PWM trim and half-span; vehicle.rudder_limit_deg = 20 in line.yaml
DEG = math.radians(1.0)


class Sims:
    """Simulator subprocesses of one test; stopped (SIGINT) at the end."""

    def __init__(self, tmp_path):
        self.tmp_path = tmp_path
        self.procs: list[Proc] = []

    def start(self, port: int, *extra: str) -> Proc:
        proc = Proc(["sim", "--config", str(LINE), "--out", f"udpout:127.0.0.1:{port}",
                     "--tlog", "", *extra], cwd=self.tmp_path)
        self.procs.append(proc)
        return proc

    def stop_all(self) -> None:
        for proc in self.procs:
            proc.stop()


@pytest.fixture
def sims(tmp_path):
    made = Sims(tmp_path)
    yield made
    made.stop_all()


@pytest.fixture
def bridges():
    made: list[Bridge] = []

    def make(port: int, *overrides: str) -> Bridge:
        bridge = Bridge(load_config(LINE, list(overrides)), f"udpin:127.0.0.1:{port}")
        made.append(bridge)
        return bridge

    yield make
    for bridge in made:
        try:
            bridge.close()
        except OSError:
            pass


def record_servo(bridge: Bridge) -> list[tuple[float, int]]:
    """(sim time s, servo 1 PWM) of every SERVO_OUTPUT_RAW the bridge receives."""
    samples: list[tuple[float, int]] = []

    def listen(msg) -> None:
        if msg.get_type() == "SERVO_OUTPUT_RAW":
            samples.append((msg.time_usec / 1e6, msg.servo1_raw))

    bridge.link.listeners.append(listen)
    return samples


def record_sent(bridge: Bridge) -> list:
    """Every message the bridge sends to the vehicle."""
    sent: list = []
    send = bridge.link.send

    def spy(msg) -> None:
        sent.append(msg)
        send(msg)

    bridge.link.send = spy
    return sent


def poll_sim_time(bridge: Bridge, servo: list[tuple[float, int]], until_s: float, wall_s: float = 10.0) -> None:
    """Poll the link until a SERVO_OUTPUT_RAW at sim time >= until_s arrived (bounded wait)."""
    deadline = time.monotonic() + wall_s
    while not (servo and servo[-1][0] >= until_s):
        assert time.monotonic() < deadline, f"no telemetry up to sim time {until_s:.1f}"
        bridge.link.poll(0.05)


def run_cli(*args: str, timeout: float = 90.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "auv_sil", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def follow(sims: Sims, sim_clock: list[str], *args: str, episodes: int = 1, config=LINE) -> dict:
    """`auv-sil follow` against a fresh simulator; returns its JSON summary."""
    port = free_udp_port()
    sims.start(port, *sim_clock)
    out = run_cli("follow", "--config", str(config), "--master", f"udpin:127.0.0.1:{port}",
                  "--controller", "los-pid", "--episodes", str(episodes), *args)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------ rudder profiles


@pytest.mark.parametrize("profile", ["sim", "ardupilot-rover", "ardusub", "px4"])
def test_each_profile_turns_the_commanded_way_and_release_hands_the_rudder_back(sims, bridges, profile):
    """Real time (x5): +15 deg turns to starboard, -15 deg to port, SERVO_OUTPUT_RAW follows, and
    release() centres the rudder (the sim's setpoint failsafe is set to 30 s so only the release
    can do it)."""
    port = free_udp_port()
    sims.start(port, "--speed", "5", "--set", "sim.failsafe_timeout_s=30")
    bridge = bridges(port, f"profile.name={profile}")
    servo = record_servo(bridge)
    sent = record_sent(bridge)
    bridge.connect()
    assert not bridge.lockstep
    obs = bridge.begin_episode(0.0, 0.0, 0.0, 1.5)
    obs = bridge.step(0.0)
    assert obs.truth is not None
    start_heading = obs.truth.heading

    for _ in range(30):
        obs = bridge.step(15 * DEG)
    assert wrap_angle(obs.truth.heading - start_heading) > 5 * DEG, "no starboard turn"
    assert abs(servo[-1][1] - (TRIM + 0.75 * FULL)) <= 10, servo[-5:]

    headings = []
    for _ in range(40):
        obs = bridge.step(-15 * DEG)
        headings.append(obs.truth.heading)
    assert wrap_angle(headings[-1] - headings[-11]) < -2 * DEG, "no port turn"
    assert abs(servo[-1][1] - (TRIM - 0.75 * FULL)) <= 10, servo[-5:]

    kinds = {m.get_type() for m in sent}
    expected = {"sim": "RC_CHANNELS_OVERRIDE", "ardupilot-rover": "RC_CHANNELS_OVERRIDE",
                "ardusub": "MANUAL_CONTROL", "px4": "COMMAND_LONG"}[profile]
    assert expected in kinds

    released_at = servo[-1][0]
    bridge.profile.release()
    poll_sim_time(bridge, servo, released_at + 2.5)
    after = [pwm for t, pwm in servo if t >= released_at + 1.0]
    assert after and all(abs(pwm - TRIM) <= 2 for pwm in after), after
    # and nothing is re-sent after the release (the keepalive stopped)
    count = len(sent)
    bridge.profile.keepalive()
    assert len(sent) == count


# ------------------------------------------------------------------ safety


def test_safety_guard_clamps_angle_rate_and_non_finite_requests():
    guard = SafetyGuard(SafetyConfig(max_rudder_deg=10.0, max_rudder_rate_deg_s=50.0))
    out = [guard.limit(a, 0.1) for a in
           (math.pi / 2, 1e9, math.nan, -math.inf, -math.pi / 2, -1e300, math.inf, 0.0)]
    assert all(math.isfinite(v) and abs(v) <= 10 * DEG + 1e-12 for v in out)
    assert all(abs(b - a) <= 5 * DEG + 1e-12 for a, b in zip([0.0] + out, out))
    assert out[1] == pytest.approx(10 * DEG)  # reached the limit, no further
    assert guard.clamped >= 7


ASKS = ([math.pi / 2] * 30 + [math.nan] * 3 + [-math.pi / 2] * 30 + [math.inf] * 3 + [1e9] * 20
        + [-1e300] * 25 + [math.nan] * 10)


@pytest.mark.parametrize("clock,profile", [("lockstep", "sim"), ("realtime", "ardupilot-rover")])
def test_nothing_the_learner_asks_gets_past_the_rudder_limits(sims, bridges, clock, profile):
    """Safety 10 deg / 10 deg/s on a 20 deg rudder: 90 deg, NaN, inf, 1e9 are clamped before
    sending, and SERVO_OUTPUT_RAW never leaves 1500 +- 200."""
    port = free_udp_port()
    sims.start(port, *(["--lockstep"] if clock == "lockstep" else ["--speed", "5"]))
    bridge = bridges(port, f"profile.name={profile}", "safety.max_rudder_deg=10",
                     "safety.max_rudder_rate_deg_s=10")
    servo = record_servo(bridge)
    sent = record_sent(bridge)
    bridge.connect()
    assert bridge.lockstep == (clock == "lockstep")
    bridge.begin_episode(0.0, 0.0, 0.0, 1.5)
    commanded = []
    for ask in ASKS:
        bridge.step(ask)
        commanded.append(bridge.rudder_rad)
    limit, per_step = 10 * DEG + 1e-12, 1 * DEG + 1e-12
    assert all(abs(a) <= limit for a in commanded)
    assert all(abs(b - a) <= per_step for a, b in zip([0.0] + commanded, commanded))
    assert max(commanded) == pytest.approx(10 * DEG) and min(commanded) == pytest.approx(-10 * DEG)

    if clock == "lockstep":  # the rudder travels in the SIM_STEP frames
        values = [m.param2 for m in sent if m.get_type() == "COMMAND_LONG" and m.command == MAV_CMD_SIM_STEP
                  and m.param1 >= 1]
    else:
        values = [(m.chan1_raw - TRIM) / FULL for m in sent if m.get_type() == "RC_CHANNELS_OVERRIDE"
                  and m.chan1_raw not in (0, 65535)]
    assert len(values) >= len(ASKS)
    assert all(math.isfinite(v) and abs(v) <= 0.5 + 1e-9 for v in values), max(values, key=abs)

    pwm = [p for _, p in servo]
    assert len(pwm) >= len(ASKS) // 2
    assert all(TRIM - FULL / 2 - 1 <= p <= TRIM + FULL / 2 + 1 for p in pwm), (min(pwm), max(pwm))
    assert max(pwm) >= TRIM + FULL / 2 - 5 and min(pwm) <= TRIM - FULL / 2 + 5  # limits reached
    if clock == "lockstep":  # one command per vehicle step: the servo never beats the rate limit
        # (in real time, commands that queue up behind late telemetry can land in one vehicle
        # step: the guard limits per bridge step, not per vehicle period; see the report)
        for (t0, p0), (t1, p1) in zip(servo, servo[1:]):
            if t1 > t0:
                assert abs(p1 - p0) <= 20 * (t1 - t0) / 0.1 + 2, ((t0, p0), (t1, p1))


@pytest.mark.parametrize("override,min_steps,max_steps", [
    ("safety.geofence_cross_track_m=2", 1, 1),  # starts 5-15 m off the line
    ("safety.geofence_radius_m=60", 300, 450),  # 60 m from the origin at 1.5 m/s
], ids=["cross_track", "radius"])
def test_geofence_ends_the_follow_episode(sims, override, min_steps, max_steps):
    summary = follow(sims, ["--lockstep"], "--set", override, episodes=2)
    assert summary["episodes"] == 2
    for episode in summary["per_episode"]:
        assert episode["termination"] == "geofence", episode
        assert min_steps <= episode["steps"] <= max_steps, episode


def test_geofence_breach_in_real_time_centres_and_releases_the_rudder(sims, bridges):
    port = free_udp_port()
    sims.start(port, "--speed", "5", "--set", "sim.failsafe_timeout_s=30")
    bridge = bridges(port, "safety.geofence_cross_track_m=3")
    servo = record_servo(bridge)
    bridge.connect()
    obs = bridge.begin_episode(0.0, 0.0, 0.0, 1.5)
    for _ in range(300):
        obs = bridge.step(20 * DEG)
        if obs.breach:
            break
    assert obs.breach and "from the path" in obs.breach, obs.breach
    assert servo[-1][1] > TRIM + 300  # was turning hard
    stopped_at = servo[-1][0]
    bridge.stop_control(obs.breach)
    assert bridge.profile.angle_rad is None  # released, no keepalive
    poll_sim_time(bridge, servo, stopped_at + 2.0)
    after = [p for t, p in servo if t >= stopped_at + 1.0]
    assert after and all(abs(p - TRIM) <= 2 for p in after), after


# ------------------------------------------------------------------ link loss


def test_killing_the_vehicle_is_reported_as_link_loss_and_recovery(sims, bridges):
    port = free_udp_port()
    sim = sims.start(port, "--speed", "5")
    bridge = bridges(port)  # link.heartbeat_timeout_s = 3 s (the default)
    bridge.connect()
    bridge.begin_episode(0.0, 0.0, 0.0, 1.5)
    for _ in range(10):
        bridge.step(5 * DEG)
    assert bridge.link.link_up
    os.kill(sim.proc.pid, signal.SIGKILL)
    sim.proc.wait(10)
    with pytest.raises(LinkError, match="link lost"):
        for _ in range(1000):  # each step waits for telemetry that never comes
            bridge.step(5 * DEG)
    link = bridge.link
    assert not link.link_up
    assert link.stats.link_losses == 1
    assert any("link lost" in e for e in link.stats.events), link.stats.events
    # the vehicle comes back on the same port: the link says so
    sims.start(port, "--speed", "5")
    deadline = time.monotonic() + 20
    while not link.link_up:
        assert time.monotonic() < deadline, "link did not recover"
        link.poll(0.1)
    assert sum("link up" in e for e in link.stats.events) == 2, link.stats.events


def test_a_restarted_vehicle_gives_live_observations_after_reconnect(sims, bridges):
    """The vehicle restarts (its clock starts again at 0) within the heartbeat timeout, so the
    link never drops; connect() again and the observations are live (not stale, not frozen)."""
    port = free_udp_port()
    sim = sims.start(port, "--lockstep")
    bridge = bridges(port)
    bridge.connect()
    bridge.begin_episode(0.0, 0.0, 0.0, 1.5)
    for _ in range(100):
        bridge.step(0.0)
    os.kill(sim.proc.pid, signal.SIGKILL)
    sim.proc.wait(10)
    heartbeats = []
    bridge.link.listeners.append(lambda m: heartbeats.append(m) if m.get_type() == "HEARTBEAT" else None)
    sims.start(port, "--lockstep")  # back within the heartbeat timeout: the link never drops
    deadline = time.monotonic() + 20
    while not heartbeats:
        assert time.monotonic() < deadline, "the restarted vehicle is silent"
        bridge.link.poll(0.1)
    bridge.connect()
    obs = bridge.begin_episode(0.0, 0.0, 0.0, 1.5)
    stale = bridge.ekf.counters["heading_stale"]
    for _ in range(10):
        obs = bridge.step(0.0)
    assert obs.time_s == pytest.approx(1.0, abs=0.15)
    assert bridge.ekf.counters["heading_stale"] == stale


# ------------------------------------------------------------------ bad config on the CLI


@pytest.mark.parametrize("how,key", [
    ("file:profile:\n  name: betaflight\n", "profile.name"),
    ("file:safety:\n  max_rudder_deg: 90\n", "safety.max_rudder_deg"),
    ("set:profile.name=mavros", "profile.name"),
    ("set:safety.max_rudder_rate_deg_s=-1", "safety.max_rudder_rate_deg_s"),
], ids=["file_profile", "file_limit", "set_profile", "set_rate"])
def test_bad_config_on_the_command_line_exits_2_naming_the_key(tmp_path, how, key):
    kind, text = how.split(":", 1)
    if kind == "file":
        config = tmp_path / "bad.yaml"
        config.write_text(text)
        args = ["--config", str(config)]
    else:
        config = LINE
        args = ["--config", str(LINE), "--set", text]
    out = run_cli("follow", *args, "--master", f"udpin:127.0.0.1:{free_udp_port()}", timeout=30)
    assert out.returncode == 2, (out.returncode, out.stderr[-2000:])
    assert key in out.stderr and str(config) in out.stderr
    assert "Traceback" not in out.stderr and "Traceback" not in out.stdout


# ------------------------------------------------------------------ follow over the real link


@pytest.mark.parametrize("task,max_mean_d,max_rms", [("line", 2.0, 4.0), ("sinusoid", 3.0, 4.5)])
def test_follow_los_pid_in_lockstep(sims, task, max_mean_d, max_rms):
    """configs/line.yaml and configs/sinusoid.yaml (A 10 m, lambda 100 m), 2 episodes each,
    starting 5-15 m off the path (the start transient is in the figures)."""
    summary = follow(sims, ["--lockstep"], episodes=2, config=CONFIGS / f"{task}.yaml")
    assert summary["task"] == task and summary["lockstep"] is True
    assert [e["termination"] for e in summary["per_episode"]] == ["path_end", "path_end"]
    assert summary["mean_abs_d_m"] < max_mean_d, summary
    assert summary["rms_cross_track_m"] < max_rms, summary
    assert summary["refused_telemetry"] == {}


@pytest.mark.parametrize("task", ["line", "sinusoid"])
def test_follow_los_pid_in_real_time(sims, task):
    """x10 real time, one short episode (60 m) starting 3 m off the path."""
    summary = follow(sims, ["--speed", "10"], "--set", "path.length_m=60",
                     "--set", "episode.start_offset_min_m=3", "--set", "episode.start_offset_max_m=3",
                     config=CONFIGS / f"{task}.yaml")
    assert summary["task"] == task and summary["lockstep"] is False
    assert summary["per_episode"][0]["termination"] == "path_end", summary
    assert summary["mean_abs_d_m"] < 3.0, summary
    assert summary["rms_cross_track_m"] < 4.0, summary

