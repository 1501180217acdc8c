"""The rerun recording: a Recorder's .rrd read back, three processes' parts as one recording, and
`auv-sil replay` of .tlogs written by the simulator and by MAVProxy relaying it."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest
import rerun as rr
from rerun.chunk import RrdReader

from auv_sil.config import ConfigError, dump_config, load_config
from auv_sil.mav import MAV_CMD_SIM_RESET, PWM_IGNORE, mavlink
from auv_sil.recording import Recorder, merge_parts, part_path, recording_id_for
from autopilot_bridge.paths import make_path
from conftest import CONFIGS, REPO, MavProxy, Proc, client, command, free_udp_port, wait_for

STEP_ENTITIES = ["/world/auv/truth", "/world/auv/estimate", "/world/auv/estimate/uncertainty",
                 "/world/auv/heading", "/world/los/S", "/world/los/P", "/world/los/d",
                 "/plots/d", "/plots/course_error", "/plots/rudder", "/plots/env_reward",
                 "/plots/epsilon", "/plots/loss"]


@pytest.fixture(autouse=True)
def strict_rerun():
    before = rr.strict_mode()
    rr.set_strict_mode(True)  # a wrong rerun call raises instead of warning
    yield
    rr.set_strict_mode(before)


def read_rrd(path: Path) -> dict[str, list[dict]]:
    """entity -> rows, each a dict of timelines (sim_time in ns) and component values."""
    rows: dict[str, list[dict]] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n not in ("rerun.controls.RowId", "log_time", "wall_time")]
        columns = {}
        for name in names:
            column = batch.column(name)
            if name == "sim_time":
                column = column.cast("int64")
            columns[name] = column.to_pylist()
        for i in range(chunk.num_rows):
            row = {name: values[i] for name, values in columns.items()}
            row["static"] = chunk.is_static
            rows.setdefault(chunk.entity_path, []).append(row)
    return rows


def temporal(rows: dict[str, list[dict]], entity: str) -> list[dict]:
    return sorted((r for r in rows.get(entity, []) if not r["static"]),
                  key=lambda r: (r.get("sim_time", 0), r.get("step", 0)))


def observation(i: int) -> SimpleNamespace:
    """A synthetic bridge Observation: the AUV 6 m east of a northward line, closing in."""
    north, east = 1.5 * i, 6.0 - 0.1 * i
    est = SimpleNamespace(north=north + 0.2, east=east - 0.1, heading=math.radians(-10),
                          position_covariance=((4.0, 0.5), (0.5, 1.0)))
    truth = SimpleNamespace(north=north, east=east, heading=math.radians(-9))
    return SimpleNamespace(
        d=east, cross_track=east - 0.1, truth_cross_track=east, course_error=math.radians(5 + i),
        estimate=est, truth=truth, point=(north + 0.2, 0.0), target=(north + 10.2, 0.0))


def test_recorder_writes_the_scene_series_and_events_on_three_timelines(tmp_path):
    config = load_config(CONFIGS / "line.yaml")
    out = tmp_path / "run.rrd"
    rec = Recorder.open(config.recording, "rid-0001", "learner", save_path=out, name="unit test")
    rec.log_path(make_path(config.path))
    for i in range(30):
        rec.log_step(100 + i, 3, 50.0 + 0.1 * i, observation(i), rudder=math.radians(10), env_reward=-0.1 * i,
                     epsilon=0.5, loss=None if i < 5 else 0.01 * i)
        if i == 12:
            rec.log_human_reward(0.8, 50.0 + 0.1 * 11, step=111, position=(16.5, 4.9), note="good")
    rec.log_event("geofence close", "WARNING")
    rec.log_episode_end(3, 4.5, env_return=-43.5, steps=30, termination="path_end", rudder_travel_deg_s=2.5)
    rec.close()

    reader = RrdReader(out)
    (store,) = reader.recordings()
    assert (store.application_id, store.recording_id) == ("auv-sil", "rid-0001")
    assert len(reader.blueprints()) == 1  # the default blueprint travels with the scene owner's part
    rows = read_rrd(out)
    for entity in STEP_ENTITIES + ["/world/path", "/events/learner", "/plots/tracking_error", "/plots/rudder_travel",
                                   "/world/human_reward"]:
        assert entity in rows, f"{entity} missing; got {sorted(rows)}"

    (path_row,) = [r for r in rows["/world/path"] if "LineStrips2D:strips" in r]
    assert path_row["static"]
    strip = path_row["LineStrips2D:strips"][0]
    assert strip[0] == pytest.approx([0.0, 0.0]) and strip[-1] == pytest.approx([0.0, -150.0])  # x=east, y=-north

    d = temporal(rows, "/plots/d")
    assert [r["Scalars:scalars"][0] for r in d] == pytest.approx([6.0 - 0.1 * i for i in range(30)])
    assert [r["step"] for r in d] == list(range(100, 130))
    assert {r["episode"] for r in d} == {3}
    assert [r["sim_time"] for r in d] == [round((50.0 + 0.1 * i) * 1e9) for i in range(30)]
    course = temporal(rows, "/plots/course_error")
    assert course[3]["Scalars:scalars"][0] == pytest.approx(8.0)  # degrees at the display edge
    assert len(temporal(rows, "/plots/loss")) == 25  # None is not logged

    truth = temporal(rows, "/world/auv/truth")
    assert truth[10]["Points2D:positions"][0] == pytest.approx([6.0 - 1.0, -15.0], abs=1e-4)
    styles = [r for r in rows["/world/auv/truth"] if r["static"]]
    assert styles and "Points2D:colors" in styles[0]  # the style is static, steps carry positions only
    arrow = temporal(rows, "/world/auv/heading")[0]["Arrows2D:vectors"][0]
    assert math.hypot(*arrow) == pytest.approx(config.recording.heading_arrow_m, rel=1e-4)
    assert arrow[0] < 0 and arrow[1] < 0  # heading -10 deg: north-west is up-left
    ellipse = temporal(rows, "/world/auv/estimate/uncertainty")[0]["LineStrips2D:strips"][0]
    radius = max(math.hypot(x - (6.0 - 0.1), y + 0.2) for x, y in ellipse)
    assert radius == pytest.approx(2.0 * math.sqrt(4.0 + 0.2), rel=0.05)  # 2 sigma of the major axis
    d_segment = temporal(rows, "/world/los/d")[0]["LineStrips2D:strips"][0]
    assert d_segment[1] == pytest.approx([0.0, -0.2], abs=1e-4)  # ends at P

    (reward,) = temporal(rows, "/plots/human_reward")
    assert reward["Scalars:scalars"] == [0.8]
    assert reward["sim_time"] == round(51.1 * 1e9) and reward["step"] == 111
    marker = temporal(rows, "/world/human_reward")[0]
    assert marker["Points2D:positions"] == [pytest.approx([4.9, -16.5])] and "Points2D:labels" not in marker
    texts = [r["TextLog:text"][0] for r in temporal(rows, "/events/learner")]
    assert "geofence close" in texts and not any("human reward" in t for t in texts)  # credits apart
    (credit,) = [r["TextLog:text"][0] for r in temporal(rows, "/credits/learner")]
    assert credit.startswith("human reward +0.80")
    assert any(t.startswith("episode 3 ended (path_end)") for t in texts)
    warn = [r for r in temporal(rows, "/events/learner") if r["TextLog:text"][0] == "geofence close"][0]
    assert warn["TextLog:level"] == ["WARN"] and warn["step"] == 129  # stamped with the current step
    (error,) = temporal(rows, "/plots/tracking_error")
    assert error["Scalars:scalars"] == [4.5] and error["episode"] == 3


def blueprint_views(path: Path) -> dict[str, tuple[str, list[str]]]:
    """The layout stored in an .rrd: view name -> (origin, contents queries)."""
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    names, queries = {}, {}
    for chunk in reader.stream(store=store):
        batch = chunk.to_record_batch()
        view = "/".join(chunk.entity_path.split("/")[:3])
        if "ViewBlueprint:display_name" in batch.schema.names:
            names[view] = (batch.column("ViewBlueprint:display_name").to_pylist()[0][0],
                           batch.column("ViewBlueprint:space_origin").to_pylist()[0][0])
        if "ViewContents:query" in batch.schema.names:
            queries[view] = batch.column("ViewContents:query").to_pylist()[0]
    return {name: (origin, queries.get(view, [])) for view, (name, origin) in names.items()}


def test_scene_keeps_only_the_current_episode_bright_and_scopes_human_reward_markers(tmp_path):
    config = load_config(CONFIGS / "line.yaml", ["recording.human_reward_window_s=2"])
    out = tmp_path / "run.rrd"
    rec = Recorder.open(config.recording, "rid-scope", "learner", save_path=out)
    rec.log_path(make_path(config.path))
    ends = {}
    for episode in (1, 2):
        for i in range(60):  # 6 s of vehicle time per episode, a human reward every other step
            t = 100.0 * episode + 0.1 * i
            rec.log_step(1000 * episode + i, episode, t, observation(i), 0.0, -0.1, 0.5, 0.01)
            if i % 2:
                rec.log_human_reward(0.8 if i % 4 == 1 else -0.5, t, step=i, episode=episode, position=(1.5 * i, 6.0))
        rec.log_episode_end(episode, 3.0, env_return=-10.0)
        ends[episode] = round((100.0 * episode + 5.9) * 1e9)
    rec.close()
    rows = read_rrd(out)

    markers = temporal(rows, "/world/human_reward")
    batches = [r for r in markers if "Points2D:positions" in r]
    clears = [r for r in markers if "Clear:is_recursive" in r]
    assert sorted(r["sim_time"] for r in clears) == [ends[1], ends[2]]  # cleared at each episode's end
    # A batch holds this episode's markers of the last 2 s (+1 s until trimmed): 10-15 at 5 per s,
    # never the whole run's 60.
    assert max(len(r["Points2D:positions"]) for r in batches) <= 15
    assert all(len(r["Points2D:positions"]) <= 5 for r in batches if r["sim_time"] < round(101.0 * 1e9))
    assert all("Points2D:labels" not in r for r in markers)
    for r in batches:  # every marker shown lies on this episode's track (north 1.5 m per step)
        assert r["episode"] in (1, 2) and all(y <= 0 for _, y in r["Points2D:positions"])
    # This episode's track is one polyline, re-sent as it grows, cleared at the end; each ended
    # episode leaves one faded polyline of its whole track.
    track = [r for r in temporal(rows, "/world/track/truth") if "LineStrips2D:strips" in r]
    assert track and all(r["episode"] in (1, 2) for r in track)
    assert len(track[-1]["LineStrips2D:strips"][0]) >= 60 - 10
    earlier = temporal(rows, "/world/earlier_tracks")
    assert [r["sim_time"] for r in earlier] == [ends[1], ends[2]]
    assert all(len(r["LineStrips2D:strips"][0]) == 60 for r in earlier)
    assert sorted(r["sim_time"] for r in temporal(rows, "/world/track") if "Clear:is_recursive" in r) == [ends[1], ends[2]]
    # The vehicle outline at every step, and the follow view's frame with it.
    assert len(temporal(rows, "/world/auv/hull")) == 120 and len(temporal(rows, "/world/follow")) == 120
    hull = temporal(rows, "/world/auv/hull")[5]["LineStrips2D:strips"][0]
    assert math.dist(hull[0], hull[-1]) < 1e-6 and max(math.dist(a, b) for a in hull for b in hull) > 4.0


def test_layout_has_one_unit_per_plot_and_a_view_following_the_vehicle(tmp_path):
    with Recorder.open(load_config(None).recording, "rid-layout", "learner", save_path=tmp_path / "r.rrd") as rec:
        rec.log_event("up")
    views = blueprint_views(tmp_path / "r.rrd")
    plots = {name: [q.split("/")[-1] for q in queries] for name, (origin, queries) in views.items() if origin == "/plots"}
    together = {frozenset(entities) for entities in plots.values()}
    for a, b in [("epsilon", "loss"), ("episode_return", "tracking_error"), ("env_reward", "d"), ("d", "rudder")]:
        assert not any({a, b} <= group for group in together), f"{a} and {b} share a plot: {plots}"
    assert {"epsilon"} in together and {"loss"} in together and {"tracking_error"} in together
    assert {"rudder_travel"} in together  # beside every tracking error, the rudder it cost
    assert not any("cross_track" in group for group in together)  # the estimate's d, not a copy under it
    origins = {origin for origin, _ in views.values()}
    assert {"/world", "/world/follow", "/events", "/credits"} <= origins


def test_three_processes_write_parts_of_one_recording(tmp_path):
    config = load_config(None)
    rid = recording_id_for(tmp_path)
    parts = []
    whole_track = replace(config.recording, trail_s=0)  # the blueprint then shows all history
    for role in ("learner", "sim", "station"):
        path = part_path(tmp_path, role)
        parts.append(path)
        with Recorder.open(whole_track, rid, role, save_path=path) as rec:
            rec.set_time(1.0 + len(parts))
            rec.log_event(f"{role} up")
    assert part_path(tmp_path, "learner").name == "recording.learner.2.rrd"  # a resumed run adds a part
    ids = {(s.application_id, s.recording_id) for p in parts for s in RrdReader(p).recordings()}
    assert ids == {("auv-sil", rid)}
    assert [len(RrdReader(p).blueprints()) for p in parts] == [1, 0, 0]  # only the scene owner's
    merged = merge_parts(parts, tmp_path / "run.rrd")
    (store,) = RrdReader(merged).recordings()
    assert store.recording_id == rid
    assert len(RrdReader(merged).blueprints()) == 1  # the layout travels with the merged file
    assert "following the vehicle (grid 10 m)" in blueprint_views(merged)
    rows = read_rrd(merged)
    assert {e for e in rows if e.startswith("/events/")} == {"/events/learner", "/events/sim", "/events/station"}
    # A recording id in the config wins, so separately started processes join one recording.
    fixed = replace(config.recording, recording_id="shared-run-7")
    with Recorder.open(fixed, rid, "sim", save_path=tmp_path / "x.rrd") as rec:
        assert rec.recording_id == "shared-run-7"


def test_without_a_sink_or_when_disabled_nothing_is_recorded(tmp_path):
    config = load_config(None)
    idle = Recorder.open(config.recording, "r", "learner")  # no file, no viewer: no stream at all
    off = Recorder.open(replace(config.recording, enabled=False), "r", "learner", save_path=tmp_path / "off.rrd")
    for rec in (idle, off):
        assert not rec.enabled
        rec.log_step(1, 1, 0.1, observation(1), 0.0, 0.0, 0.5, None)
        rec.log_human_reward(-0.5, 0.1)
        rec.log_episode_end(1, 1.0)
        rec.close()
    assert not (tmp_path / "off.rrd").exists()


@pytest.mark.parametrize("key, value, message", [
    ("viewer_memory_limit", "lots", "share of RAM"),
    ("viewer_url", "http://localhost:9876", "/proxy"),
    ("batch_steps", 0, "must be in [1, 1000]"),
    ("recording_id", "has space", "letters, digits"),
])
def test_recording_config_refuses_impossible_values(key, value, message):
    with pytest.raises(ConfigError) as err:
        load_config(None, [f"recording.{key}={value}"])
    assert f"recording.{key}" in str(err.value) and message in str(err.value)


# ----------------------------------------------------------------------------- replay

def start_sim(cwd: Path, port: int, tlog: Path) -> Proc:
    return Proc(["sim", "--config", str(CONFIGS / "line.yaml"), "--speed", "10",
                 "--out", f"udpout:127.0.0.1:{port}", "--tlog", str(tlog)], cwd=cwd)


def steer(conn, seconds: float, pwm: int = 1900) -> None:
    """Arm the vehicle and hold the rudder over by RC override for `seconds` of wall time."""
    wait_for(conn, "HEARTBEAT", 20.0, lambda m: m.get_srcSystem() == 1 and m.type == mavlink.MAV_TYPE_SUBMARINE)
    ack = command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        conn.mav.rc_channels_override_send(1, 1, pwm, *([PWM_IGNORE] * 7))
        conn.recv_match(blocking=True, timeout=0.1)


def replay(tlog: Path, *extra: str) -> dict:
    done = subprocess.run([sys.executable, "-m", "auv_sil", "replay", str(tlog), *extra], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_replay_of_a_simulator_tlog_draws_track_truth_path_rudder_and_events(tmp_path):
    port = free_udp_port()
    tlog = tmp_path / "sim.tlog"
    conn = client(port)
    sim = start_sim(tmp_path, port, tlog)
    try:
        steer(conn, 1.5)  # ~15 s of vehicle time at --speed 10
        ack = command(conn, MAV_CMD_SIM_RESET, 0.0, 0.0, 0.0, 1.5, 7.0, 1.0, 0.0)  # an episode starts
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        steer(conn, 1.5)
    finally:
        code = sim.stop()
        conn.close()
    assert code == 0, sim.stderr[-2000:]
    dump_config(load_config(CONFIGS / "line.yaml"), tmp_path / "config.yaml")  # a run directory

    summary = replay(tlog)
    rrd = tlog.with_suffix(".rrd")
    assert summary["command"] == "replay" and summary["rrd"] == str(rrd)
    assert summary["vehicle_system"] == 1 and summary["path"] == "line"
    assert summary["config"] == str(tmp_path / "config.yaml") and summary["origin"] == "config"
    assert summary["positions"] >= 10 and summary["truth"] >= 100 and summary["statustext"] >= 1

    rows = read_rrd(rrd)
    assert any(r["static"] for r in rows["/world/path"])
    truth, fixes = temporal(rows, "/world/auv/truth"), temporal(rows, "/world/auv/estimate")
    assert len(truth) == summary["truth"] and len(fixes) == summary["positions"]
    assert all("sim_time" in r for r in truth + fixes)
    # Fixes are truth + ~1 m noise (and the odd outlier): they lie near the truth of their time.
    misses = sorted(math.dist(min(truth, key=lambda r: abs(r["sim_time"] - fix["sim_time"]))["Points2D:positions"][0],
                              fix["Points2D:positions"][0]) for fix in fixes)
    assert misses[len(misses) // 2] < 3.0 and misses[int(0.8 * len(misses))] < 6.0, misses
    # Full starboard rudder turns the vehicle clockwise: from north towards east (x grows).
    assert truth[-1]["Points2D:positions"][0][0] > truth[0]["Points2D:positions"][0][0] + 5
    rudder = [r["Scalars:scalars"][0] for r in temporal(rows, "/plots/rudder")]
    assert max(rudder) == pytest.approx(20.0, abs=0.5)  # 1900 us = +rudder_limit_deg
    assert len(temporal(rows, "/plots/d")) == summary["positions"]
    assert len(temporal(rows, "/world/los/S")) == summary["positions"]
    texts = [r["TextLog:text"][0] for r in temporal(rows, "/events/replay")]
    assert any("auv-sil vehicle up" in t for t in texts) and "Armed" in texts
    assert summary["episodes"] == 1 and any("episode 1: vehicle reset" in t for t in texts)
    errors = temporal(rows, "/plots/tracking_error")  # mean |d| before and after the reset
    assert [r["episode"] for r in errors] == [0, 1] and all(r["Scalars:scalars"][0] > 0 for r in errors)
    # Rudder travel per episode from the servo output: each episode swings the rudder once from
    # neutral to full starboard (20 deg) and holds it, so travel x duration is 20 deg (the reset's
    # jump back to neutral is not travel). A stalled test process trips the failsafe (rudder to
    # neutral and back: 40 deg more); it says so in the events.
    travel = temporal(rows, "/plots/rudder_travel")
    assert [r["episode"] for r in travel] == [0, 1]
    failsafes = sum("FAILSAFE" in t for t in texts)
    for row in travel:
        times = [r["sim_time"] for r in temporal(rows, "/plots/rudder") if r["episode"] == row["episode"]]
        swung_deg = row["Scalars:scalars"][0] * (max(times) - min(times)) / 1e9  # sim_time in ns
        assert swung_deg == pytest.approx(20.0, abs=1.0) if not failsafes else swung_deg > 19.0, (swung_deg, failsafes)
    after_reset = [r for r in truth if r["episode"] == 1]
    assert after_reset and math.dist(after_reset[0]["Points2D:positions"][0], [0.0, 0.0]) < 1.0


def test_replay_of_a_mavproxy_tlog_keeps_only_the_vehicle(tmp_path):
    vehicle_port, client_port = free_udp_port(), free_udp_port()
    state = tmp_path / "mavproxy"
    mavproxy = MavProxy(state, vehicle_port, client_port, f"--logfile={state / 'mav.tlog'}")
    conn = client(client_port)
    sim = None
    try:
        sim = start_sim(tmp_path, vehicle_port, tmp_path / "sim.tlog")
        steer(conn, 2.0)
    finally:
        code = sim.stop() if sim is not None else None
        conn.close()
        mavproxy.stop()
    assert code == 0, sim.stderr[-2000:]
    tlog = state / "mav.tlog"
    assert tlog.exists() and tlog.stat().st_size > 0, sorted(p.name for p in state.rglob("*"))

    summary = replay(tlog, "--save", str(tmp_path / "mav.rrd"))
    assert summary["vehicle_system"] == 1  # MAVProxy's and the controller's own messages are not the vehicle
    assert summary["path"] is None and summary["positions"] >= 5 and summary["truth"] >= 50
    rows = read_rrd(tmp_path / "mav.rrd")
    assert "/world/path" not in rows
    fixes = temporal(rows, "/world/auv/estimate")
    assert len(fixes) == summary["positions"]
    if summary["origin"] == "first_fix":
        assert fixes[0]["Points2D:positions"][0] == pytest.approx([0.0, 0.0], abs=1e-3)
    rudder = [r["Scalars:scalars"][0] for r in temporal(rows, "/plots/rudder_pwm")]
    assert max(rudder) >= 1850  # the RC override went through MAVProxy to the vehicle and back
    assert any(r["TextLog:text"][0] == "Armed" for r in temporal(rows, "/events/replay"))


def test_replay_refuses_a_file_that_is_not_a_telemetry_log(tmp_path):
    junk = tmp_path / "notes.tlog"
    junk.write_bytes(b"this is not MAVLink at all\n" * 50)
    done = subprocess.run([sys.executable, "-m", "auv_sil", "replay", str(junk)], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, (done.stdout, done.stderr[-2000:])
    assert "notes.tlog" in done.stderr and "no MAVLink messages" in done.stderr
    assert not junk.with_suffix(".rrd").exists()


def write_rover_tlog(path: Path, seconds: float = 30.0) -> list[int]:
    """A tlog as MAVProxy records an ArduPilot Rover steering to and fro: HEARTBEAT, ATTITUDE,
    GLOBAL_POSITION_INT and SERVO_OUTPUT_RAW (servo1 = steering, 1107..1893 us) from system 1,
    each frame behind its 8-byte big-endian receive time in microseconds. Returns the PWMs."""
    import struct

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    lat0, lon0, pwms = 47.3977419, 8.5455938, []
    with open(path, "wb") as f:
        for i in range(int(seconds * 10)):
            t = 0.1 * i
            north, east = 1.5 * t, 8.0 * math.sin(t / 10)
            pwm = round(1500 + 393 * math.sin(t))
            pwms.append(pwm)
            messages = [
                mavlink.MAVLink_attitude_message(int(t * 1000), 0.0, 0.0, math.atan2(0.8 * math.cos(t / 10), 1.5), 0, 0, 0),
                mavlink.MAVLink_global_position_int_message(
                    int(t * 1000), round((lat0 + north / 111_320) * 1e7),
                    round((lon0 + east / (111_320 * math.cos(math.radians(lat0)))) * 1e7), 0, 0, 150, 0, 0, 0),
                mavlink.MAVLink_servo_output_raw_message(int(t * 1e6), 0, pwm, 0, 1500, 0, 0, 0, 0, 0),
            ]
            if i % 10 == 0:
                messages.insert(0, mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                    mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 0, mavlink.MAV_STATE_ACTIVE, 3))
            for msg in messages:
                f.write(struct.pack(">Q", int((1.8e9 + t) * 1e6)) + msg.pack(mav))
    return pwms


def test_replay_maps_the_steering_servo_to_the_rudder_through_the_profile(tmp_path):
    tlog = tmp_path / "rover.tlog"
    pwms = write_rover_tlog(tlog)
    summary = replay(tlog, "--set", "profile.name=ardupilot-rover", "--set", "path.task=line")
    assert summary["servo"] == len(pwms) and summary["path"] == "line"  # --set path.* gives a path
    rows = read_rrd(tlog.with_suffix(".rrd"))
    pwm = [r["Scalars:scalars"][0] for r in temporal(rows, "/plots/rudder_pwm")]
    rudder = [r["Scalars:scalars"][0] for r in temporal(rows, "/plots/rudder")]
    assert (min(pwm), max(pwm)) == (1107, 1893)
    # profile: trim 1500, 1100..1900 us = -+20 deg: 1107 us -> -19.65 deg, 1893 us -> +19.65 deg
    assert min(rudder) == pytest.approx(-19.65, abs=0.01) and max(rudder) == pytest.approx(19.65, abs=0.01)
    assert all(abs(r - (p - 1500) / 400 * 20) < 1e-3 for p, r in zip(pwm, rudder))
    assert len(temporal(rows, "/plots/d")) == len(pwms)  # cross-track along the configured line
    assert len(temporal(rows, "/world/auv/hull")) >= len(pwms) - 1  # the vehicle, at every attitude
    assert "steering servo (us)" in blueprint_views(tlog.with_suffix(".rrd"))
    reversed_servo = replay(tlog, "--save", str(tmp_path / "rev.rrd"), "--set", "profile.name=ardupilot-rover",
                            "--set", "profile.reversed=true")
    assert reversed_servo["path"] is None
    flipped = [r["Scalars:scalars"][0] for r in temporal(read_rrd(tmp_path / "rev.rrd"), "/plots/rudder")]
    assert flipped == pytest.approx([-r for r in rudder], abs=1e-4)
