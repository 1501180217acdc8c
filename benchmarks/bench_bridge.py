#!/usr/bin/env python
"""The bridge: estimator accuracy against the simulator's truth, and what the bridge costs per step.

Parts (each writes its section of benchmarks/results/bridge.json; --part all runs both):

  accuracy  `auv-sil sim --lockstep` in a subprocess (configs/line.yaml, default sensor noise,
            seed 0) driven by a Bridge + LosPid for --steps steps (36000 = 1 h simulated) in ONE
            episode (the EKF is never re-initialised), on a long line and on a sinusoid the vehicle
            can turn with (A 10 m, lambda 120 m). Each step compares with SIM_STATE truth:
              ekf      the EKF estimate at the step (what the features use),
              raw_held the latest raw position fix (intake.last_position_fix) held between fixes,
                       and the latest raw ATTITUDE heading,
            and at the fix instants only (1 Hz): ekf_at_fix vs raw_fix (the fix itself).
            Drift: the same figures per 5-minute window, and the 2-dof NEES of the position
            (e' P^-1 e; 2 on average for a consistent filter). The telemetry the bridge received
            is then replayed offline into fresh TelemetryIntake + NavigationEKF with other
            `estimator.velocity_noise_m_s` values (same data, so the comparison is exact; the
            replay of the default value reproduces the online figures).
  cost      per-step bridge cost: the datagrams of a recorded lockstep run are re-sent step by
            step to a Bridge's UDP socket on 127.0.0.1 and timed around link.poll (receive +
            parse + intake + EKF) and observe (estimate + guidance + features + reward); a pass
            with the listeners removed gives receive + parse alone. And the closed lockstep loop
            (sim + Bridge.step + LosPid) in steps/s beside the bare loop (the same simulator and
            VehicleLink, `link.step(0.0)` with no listeners: no intake, EKF or features), in
            --pairs pairs of --block-step blocks in alternating order on one simulator; the
            fraction of throughput the bridge costs is 1 - the median of the paired
            closed / bare ratios. CPU time per step of both processes is reported beside it
            (it hardly moves with machine load, unlike steps/s). Per-step figures are medians
            over --repeats replays; --pin off|on|both runs the loop unpinned and/or with both
            processes on one core.

    /tmp/venv/bin/python benchmarks/bench_bridge.py --part all \\
        --tasks line,sinusoid,sinusoid_60,line_follow,sinusoid_follow
    /tmp/venv/bin/python benchmarks/bench_bridge.py --part accuracy --steps 6000 --tasks line
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

from machine_info import machine  # noqa: E402  (benchmarks/ is sys.path[0])

os.environ.setdefault("MAVLINK20", "1")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from auv_sil.config import load_config  # noqa: E402
from auv_sil.mav import mavlink  # noqa: E402
from autopilot_bridge.bridge import Bridge  # noqa: E402
from autopilot_bridge.controllers import LosPid  # noqa: E402
from autopilot_bridge.episodes import start_pose as follow_start_pose, termination  # noqa: E402
from autopilot_bridge.estimator import NavigationEKF, wrap_angle  # noqa: E402
from autopilot_bridge.intake import TelemetryIntake  # noqa: E402

CONFIG = REPO / "configs" / "line.yaml"
RESULTS = REPO / "benchmarks" / "results" / "bridge.json"
NAV_TYPES = ("ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "SIM_STATE", "GPS_GLOBAL_ORIGIN")
TASKS = {
    # one long episode (--steps): a line, and sinusoids along north of 10 m amplitude
    "line": ["path.task=line", "path.length_m=6000"],
    "sinusoid": ["path.task=sinusoid", "path.length_m=6000", "path.amplitude_m=10",
                 "path.wavelength_m=100"],  # configs/sinusoid.yaml's wave, crest radius 25 m
    # lambda = 60 m: crest radius 9 m, tighter than the vehicle's 16 m at 20 deg rudder, so the
    # vehicle is turning hard all the time (the worst case for the EKF's no-side-slip model)
    "sinusoid_60": ["path.task=sinusoid", "path.length_m=6000", "path.amplitude_m=10",
                    "path.wavelength_m=60"],
    # `auv-sil follow` episodes (--episodes) as configs/line.yaml and configs/sinusoid.yaml set them
    "line_follow": ["path.task=line", "path.length_m=150"],
    "sinusoid_follow": ["path.task=sinusoid", "path.amplitude_m=10", "path.wavelength_m=100",
                        "path.length_m=200", "episode.max_steps=2000"],
}
COMMON = ["safety.geofence_radius_m=100000", "safety.geofence_cross_track_m=1000"]
START_OFFSET_M = 10.0
WINDOW_STEPS = 3000  # 5 minutes at 0.1 s


# --------------------------------------------------------------------------- helpers

def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_sim(port: int, *sets: str) -> subprocess.Popen:
    args = [sys.executable, "-m", "auv_sil", "sim", "--config", str(CONFIG), "--lockstep",
            "--out", f"udpout:127.0.0.1:{port}", "--tlog", "", "--seed", "0"]
    for s in sets:
        args += ["--set", s]
    return subprocess.Popen(args, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def stop_sim(proc: subprocess.Popen) -> None:
    """Stop the simulator we started, by its pid."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def rms(values) -> float:
    a = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(a * a))) if a.size else math.nan


def r4(x: float) -> float:
    return round(float(x), 4)


def controller(config) -> LosPid:
    g = config.guidance
    return LosPid(g.pid_kp, g.pid_ki, g.pid_kd, math.radians(config.safety.max_rudder_deg))


def start_pose(bridge: Bridge) -> tuple[float, float, float, float]:
    """10 m to starboard of the path start, on the path's course, at cruise speed."""
    p = bridge.path.paper_point(*bridge.path.start)
    course = p.tangent_course
    return (p.north - START_OFFSET_M * math.sin(course), p.east + START_OFFSET_M * math.cos(course),
            course, 1.5)


def begin_episode_offline(bridge: Bridge, pose) -> None:
    """Bridge.begin_episode without the SIM_RESET command (no vehicle on the other end)."""
    bridge.link.command_ok = lambda *a, **k: None
    bridge.lockstep = True
    bridge.begin_episode(*pose)


# --------------------------------------------------------------------------- accuracy
class Recorder:
    """Keeps what the bridge received: nav datagrams for the replay, all of them for the cost part."""

    def __init__(self, keep_all_steps: int):
        self.step = 0
        self.nav: list[tuple[int, bytes]] = []
        self.all: list[list[bytes]] = [[]]
        self.keep_all_steps = keep_all_steps
        self.attitude_yaw: float | None = None

    def __call__(self, msg) -> None:
        kind = msg.get_type()
        buf = bytes(msg.get_msgbuf())
        if kind in NAV_TYPES:
            self.nav.append((self.step, buf))
        if kind == "ATTITUDE":
            self.attitude_yaw = msg.yaw
        if self.step <= self.keep_all_steps:
            while len(self.all) <= self.step:
                self.all.append([])
            self.all[self.step].append(buf)


class Errors:
    """Per-step errors against truth (the same code online and in the replay)."""

    def __init__(self):
        self.ekf_pos, self.held_pos, self.ekf_head, self.raw_head, self.nees = [], [], [], [], []
        self.ekf_at_fix, self.raw_fix = [], []
        self.pos_std = []
        self._last_fix_time = None

    def add(self, est, truth, fix, raw_yaw) -> None:
        en, ee = est.north - truth.north, est.east - truth.east
        self.ekf_pos.append(math.hypot(en, ee))
        self.ekf_head.append(abs(wrap_angle(est.heading - truth.heading)))
        (pnn, pne), (_, pee) = est.position_covariance
        det = pnn * pee - pne * pne
        self.nees.append((pee * en * en - 2 * pne * en * ee + pnn * ee * ee) / det if det > 0 else math.nan)
        self.pos_std.append(math.sqrt(max(pnn + pee, 0.0) / 2))
        if raw_yaw is not None:
            self.raw_head.append(abs(wrap_angle(raw_yaw - truth.heading)))
        if fix is not None:
            t_fix, fn, fe = fix
            self.held_pos.append(math.hypot(fn - truth.north, fe - truth.east))
            if t_fix != self._last_fix_time and abs(t_fix - truth.time_s) < 1e-6:
                self._last_fix_time = t_fix
                self.raw_fix.append(self.held_pos[-1])
                self.ekf_at_fix.append(self.ekf_pos[-1])

    def summary(self) -> dict:
        def stats(v, deg=False):
            a = np.degrees(v) if deg else np.asarray(v)
            return {"rms": r4(rms(a)), "median": r4(np.median(a)), "p95": r4(np.percentile(a, 95)),
                    "max": r4(np.max(a)), "n": int(a.size)}

        out = {
            "position_m": {"ekf": stats(self.ekf_pos), "raw_held": stats(self.held_pos),
                           "ekf_at_fix": stats(self.ekf_at_fix), "raw_fix": stats(self.raw_fix)},
            "heading_deg": {"ekf": stats(self.ekf_head, True), "raw": stats(self.raw_head, True)},
            "nees_position_mean": r4(np.nanmean(self.nees)),
        }
        p = out["position_m"]
        out["position_rms_reduction"] = {
            "ekf_vs_raw_held": r4(1 - p["ekf"]["rms"] / p["raw_held"]["rms"]),
            "ekf_vs_raw_fix_at_fix_instants": r4(1 - p["ekf_at_fix"]["rms"] / p["raw_fix"]["rms"]),
        }
        h = out["heading_deg"]
        out["heading_rms_reduction"] = r4(1 - h["ekf"]["rms"] / h["raw"]["rms"])
        windows = []
        for i in range(0, len(self.ekf_pos), WINDOW_STEPS):
            sl = slice(i, i + WINDOW_STEPS)
            windows.append({"from_min": round(i * 0.1 / 60, 1),
                            "ekf_pos_rms_m": r4(rms(self.ekf_pos[sl])),
                            "ekf_pos_max_m": r4(max(self.ekf_pos[sl])),
                            "ekf_heading_rms_deg": r4(math.degrees(rms(self.ekf_head[sl]))),
                            "pos_std_mean_m": r4(np.mean(self.pos_std[sl])),
                            "nees_mean": r4(np.nanmean(self.nees[sl]))})
        out["windows_5min"] = windows
        return out


def closed_loop_run(task: str, steps: int, keep_all_steps: int = 0, episodes: int = 0) -> dict:
    """Lockstep Bridge + LosPid: one long episode of `steps` steps (the EKF is never
    re-initialised), or with `episodes` > 0 that many `auv-sil follow` episodes (its start poses
    and termination). Returns online errors, gating counters and the recording for the replay."""
    overrides = COMMON + TASKS[task]
    config = load_config(CONFIG, overrides)
    port = free_port()
    sim = start_sim(port)
    bridge = Bridge(config, f"udpin:127.0.0.1:{port}")
    rec = Recorder(keep_all_steps)
    bridge.link.listeners.insert(0, rec)
    ctl = controller(config)
    errors = Errors()
    begins: dict[int, tuple] = {}  # nav index just after a begin_episode -> its pose
    evaluated: set[int] = set()  # recorder step ids after which the errors were taken
    xte: list[float] = []
    total_steps = 0
    try:
        bridge.connect()
        rng = np.random.default_rng(config.episode.seed)
        started = time.perf_counter()
        for episode in range(max(episodes, 1)):
            if episodes:
                p = follow_start_pose(bridge.path, config.episode, rng)
                pose = (p.north, p.east, p.heading, p.speed)
            else:
                pose = start_pose(bridge)
            rec.step += 1  # the reset's telemetry is a group of its own
            obs = bridge.begin_episode(*pose)
            begins[len(rec.nav)] = pose
            ctl.reset()
            n = 0
            while True:
                rec.step += 1
                obs = bridge.step(ctl(obs, config.link.control_period_s))
                n += 1
                evaluated.add(rec.step)
                errors.add(obs.estimate, obs.truth, bridge.intake.last_position_fix, rec.attitude_yaw)
                if n > 300 or not episodes:
                    xte.append(obs.truth_cross_track)
                if episodes:
                    if termination(obs.d, obs.finished, n, config.episode, obs.breach):
                        break
                elif n >= steps:
                    break
            total_steps += n
        wall = time.perf_counter() - started
        counters = {k: v for k, v in sorted(bridge.ekf.counters.items()) if v}
        refused = dict(bridge.intake.refused)
    finally:
        bridge.close()
        stop_sim(sim)
    gated = counters.get("velocity_gated", 0)
    velocity_total = gated + counters.get("velocity_accepted", 0) + counters.get("velocity_reacquired", 0)
    return {
        "overrides": overrides, "begins": begins, "evaluated": evaluated, "recorder": rec,
        "errors": errors, "wall_s": wall, "counters": counters, "refused": refused,
        "steps": total_steps, "episodes": episodes,
        "velocity_gated_fraction": gated / velocity_total if velocity_total else math.nan,
        "truth_cross_track_rms_m": rms(xte[300:] if not episodes else xte),  # after 30 s
    }


def replay(run: dict, estimator_overrides: list[str]) -> tuple[Errors, dict]:
    """The recorded nav telemetry into a fresh intake + EKF built from the same config + overrides,
    re-initialised where the bridge began its episodes."""
    from auv_sil.geodesy import GeodeticOrigin

    config = load_config(CONFIG, run["overrides"] + estimator_overrides)
    ekf = NavigationEKF(config.estimator)
    link = config.link
    origin = GeodeticOrigin(link.origin_lat_deg, link.origin_lon_deg, link.origin_alt_m)
    intake = TelemetryIntake(ekf, origin, link.position_source, link.max_time_skew_s)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    errors = Errors()
    raw_yaw = None
    nav = run["recorder"].nav

    def feed(buf: bytes) -> None:
        nonlocal raw_yaw, origin
        for msg in parser.parse_buffer(buf) or []:
            if msg.get_type() == "GPS_GLOBAL_ORIGIN":
                origin = GeodeticOrigin(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude / 1000)
                intake.origin = origin
            if msg.get_type() == "ATTITUDE":
                raw_yaw = msg.yaw
            intake.feed(msg)

    i = 0
    while i < len(nav):
        group = nav[i][0]
        while i < len(nav) and nav[i][0] == group:
            feed(nav[i][1])
            i += 1
        if i in run["begins"]:  # what Bridge.begin_episode does after the SIM_RESET
            if hasattr(intake, "start_epoch"):
                intake.start_epoch()
            ekf.initialize(intake.vehicle_time_s or 0.0, *run["begins"][i])
        if group in run["evaluated"]:
            errors.add(ekf.estimate(intake.vehicle_time_s), intake.truth, intake.last_position_fix, raw_yaw)
    counters = {k: v for k, v in sorted(ekf.counters.items()) if v}
    return errors, counters


def part_accuracy(args) -> dict:
    out = {"long_run_steps": args.steps, "long_run_simulated_s": args.steps * 0.1,
           "start_offset_m": START_OFFSET_M,
           "sensor_noise": "sensors section defaults via configs/line.yaml (heading 0.5 deg, "
                           "position 1 m, 5% outliers of 20 m, 5% dropouts, velocity 0.02 m/s)",
           "tasks": {}}
    for task in args.tasks:
        episodes = args.episodes if task.endswith("_follow") else 0
        print(f"accuracy: {task}, {f'{episodes} episodes' if episodes else f'{args.steps} steps'} ...",
              file=sys.stderr, flush=True)
        run = closed_loop_run(task, args.steps, episodes=episodes)
        online = run["errors"].summary()
        entry = {
            "overrides": run["overrides"], "steps": run["steps"], "episodes": episodes or 1,
            "wall_s": round(run["wall_s"], 1), "steps_per_s": round(run["steps"] / run["wall_s"], 1),
            "truth_cross_track_rms_m_after_30s": r4(run["truth_cross_track_rms_m"]),
            "ekf_counters": run["counters"], "refused_telemetry": run["refused"],
            "velocity_gated_fraction": r4(run["velocity_gated_fraction"]),
            "online": online, "velocity_noise_replay": {},
        }
        for vn in args.velocity_noise:
            errs, counters = replay(run, [f"estimator.velocity_noise_m_s={vn}"])
            s = errs.summary()
            gated = counters.get("velocity_gated", 0)
            total = gated + counters.get("velocity_accepted", 0) + counters.get("velocity_reacquired", 0)
            entry["velocity_noise_replay"][str(vn)] = {
                "ekf_pos_rms_m": s["position_m"]["ekf"]["rms"],
                "ekf_pos_p95_m": s["position_m"]["ekf"]["p95"],
                "ekf_at_fix_rms_m": s["position_m"]["ekf_at_fix"]["rms"],
                "ekf_heading_rms_deg": s["heading_deg"]["ekf"]["rms"],
                "nees_position_mean": s["nees_position_mean"],
                "velocity_gated_fraction": r4(gated / total) if total else None,
                "position_gated": counters.get("position_gated", 0),
                "position_reacquired": counters.get("position_reacquired", 0),
                "last_window_pos_rms_m": s["windows_5min"][-1]["ekf_pos_rms_m"],
            }
            print(f"  velocity_noise {vn}: {entry['velocity_noise_replay'][str(vn)]}", file=sys.stderr, flush=True)
        out["tasks"][task] = entry
        p = online["position_m"]
        print(f"  online: ekf pos rms {p['ekf']['rms']} m vs raw held {p['raw_held']['rms']} m, "
              f"at fixes {p['ekf_at_fix']['rms']} vs {p['raw_fix']['rms']}; heading "
              f"{online['heading_deg']['ekf']['rms']} vs {online['heading_deg']['raw']['rms']} deg",
              file=sys.stderr, flush=True)
    return out


# --------------------------------------------------------------------------- cost
def per_step_cost(steps_data: list[list[bytes]], run: dict, repeats: int) -> dict:
    """Re-send each recorded step's datagrams to a Bridge and time poll + observe."""
    config = load_config(CONFIG, run["overrides"])
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    results = {"receive_parse_us": [], "receive_parse_intake_ekf_us": [], "observe_us": [],
               "total_us": [], "cpu_send_receive_parse_us": [], "cpu_send_full_us": []}
    pre, steps_data = steps_data[0] + steps_data[1], steps_data[1:]  # connect + reset telemetry
    n_steps = len(steps_data) - 1
    for rep in range(repeats):
        for with_listeners in (False, True):
            port = free_port()
            bridge = Bridge(config, f"udpin:127.0.0.1:{port}")
            ctl = controller(config)
            saved = list(bridge.link.listeners)
            if not with_listeners:
                bridge.link.listeners.clear()
            try:
                for buf in pre:  # the session start: origin, first telemetry, the reset
                    sender.sendto(buf, ("127.0.0.1", port))
                bridge.link.poll(0.05)
                bridge.link.listeners[:] = saved
                begin_episode_offline(bridge, next(iter(run["begins"].values())))
                if not with_listeners:
                    bridge.link.listeners.clear()
                obs = bridge.last
                t_poll, t_obs = [], []
                cpu0 = time.process_time()
                for k in range(1, n_steps + 1):
                    for buf in steps_data[k]:
                        sender.sendto(buf, ("127.0.0.1", port))
                    t0 = time.perf_counter()
                    bridge.link.poll(0.0)
                    t1 = time.perf_counter()
                    if with_listeners:
                        bridge.rudder_rad = bridge.safety.limit(ctl(obs, 0.1), 0.1)
                        obs = bridge.observe(bridge.intake.vehicle_time_s, 0.1)
                        t_obs.append(time.perf_counter() - t1)
                    t_poll.append(t1 - t0)
                cpu = (time.process_time() - cpu0) / n_steps * 1e6
                results["cpu_send_full_us" if with_listeners else "cpu_send_receive_parse_us"].append(cpu)
                if with_listeners:
                    results["receive_parse_intake_ekf_us"].append(statistics.median(t_poll) * 1e6)
                    results["observe_us"].append(statistics.median(t_obs) * 1e6)
                    results["total_us"].append(statistics.median(
                        [a + b for a, b in zip(t_poll, t_obs)]) * 1e6)
                    results["mean_total_us_" + str(rep)] = (sum(t_poll) + sum(t_obs)) / n_steps * 1e6
                else:
                    results["receive_parse_us"].append(statistics.median(t_poll) * 1e6)
            finally:
                bridge.link.close()
    sender.close()
    means = [v for k, v in results.items() if k.startswith("mean_total_us_")]
    out = {k: round(statistics.median(v), 1) for k, v in results.items() if not k.startswith("mean_")}
    out["mean_total_us"] = round(statistics.median(means), 1)
    out["cpu_bridge_extra_us"] = round(out["cpu_send_full_us"] - out["cpu_send_receive_parse_us"], 1)
    out["in_process"] = in_process_cost(steps_data, pre, run, repeats)
    out["steps_timed"] = n_steps
    out["repeats"] = repeats
    out["datagrams_per_step"] = round(sum(len(s) for s in steps_data[1:]) / n_steps, 2)
    return out


def in_process_cost(steps_data: list[list[bytes]], pre: list[bytes], run: dict, repeats: int) -> dict:
    """The same steps without sockets: parse_buffer, the link's per-message handling and the
    listeners (intake + EKF), then observe; CPU time (process_time) per step, medians."""
    config = load_config(CONFIG, run["overrides"])
    out = {"parse_us": [], "intake_ekf_us": [], "observe_us": [], "total_us": []}
    n_steps = len(steps_data) - 1
    for _ in range(repeats):
        bridge = Bridge(config, f"udpin:127.0.0.1:{free_port()}")
        link = bridge.link
        note = getattr(link, "_note", None) or (lambda m: [f(m) for f in link.listeners])
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        ctl = controller(config)
        try:
            for buf in pre:
                for msg in parser.parse_buffer(buf) or []:
                    note(msg)
            begin_episode_offline(bridge, next(iter(run["begins"].values())))
            obs = bridge.last
            parse = feed = observe = 0.0
            for k in range(1, n_steps + 1):
                c0 = time.process_time()
                msgs = [m for buf in steps_data[k] for m in (parser.parse_buffer(buf) or [])]
                c1 = time.process_time()
                for msg in msgs:
                    note(msg)
                c2 = time.process_time()
                bridge.rudder_rad = bridge.safety.limit(ctl(obs, 0.1), 0.1)
                obs = bridge.observe(bridge.intake.vehicle_time_s, 0.1)
                c3 = time.process_time()
                parse, feed, observe = parse + c1 - c0, feed + c2 - c1, observe + c3 - c2
        finally:
            link.close()
        for key, value in (("parse_us", parse), ("intake_ekf_us", feed), ("observe_us", observe),
                           ("total_us", parse + feed + observe)):
            out[key].append(value / n_steps * 1e6)
    return {k: round(statistics.median(v), 1) for k, v in out.items()}


def proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (from /proc; 10 ms ticks)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def loop_throughput(block: int, pairs: int, pin: bool = False) -> dict:
    """Closed loop (Bridge.step + LosPid) vs bare VehicleLink.step on the same simulator, in
    `pairs` pairs of `block`-step blocks in alternating order. Paired ratios cancel most of the
    drift in machine load; the CPU time of each side (this process: time.process_time; the
    simulator: /proc) is measured too, because it hardly depends on the load.
    pin: this process and the simulator on one core (os.sched_setaffinity) for the timing."""
    config = load_config(CONFIG, COMMON + TASKS["line"])
    port = free_port()
    sim = start_sim(port)
    saved_affinity = os.sched_getaffinity(0)
    if pin:
        core = {min(saved_affinity)}
        os.sched_setaffinity(0, core)
        os.sched_setaffinity(sim.pid, core)
    bridge = Bridge(config, f"udpin:127.0.0.1:{port}")
    ctl = controller(config)
    rate = {"closed": [], "bare": []}
    cpu = {"closed": [0.0, 0.0], "bare": [0.0, 0.0]}  # [bridge process, simulator] seconds
    saved = []
    try:
        bridge.connect()
        saved = list(bridge.link.listeners)
        obs = bridge.begin_episode(*start_pose(bridge))
        for _ in range(300):  # warm-up
            obs = bridge.step(ctl(obs, 0.1))
        link = bridge.link
        for pair in range(pairs):
            for kind in (("closed", "bare") if pair % 2 == 0 else ("bare", "closed")):
                if kind == "closed":
                    link.listeners[:] = saved
                    obs = bridge.begin_episode(*start_pose(bridge))
                    ctl.reset()
                    c0, s0, t0 = time.process_time(), proc_cpu_s(sim.pid), time.perf_counter()
                    for _ in range(block):
                        obs = bridge.step(ctl(obs, 0.1))
                else:
                    link.listeners.clear()
                    c0, s0, t0 = time.process_time(), proc_cpu_s(sim.pid), time.perf_counter()
                    for _ in range(block):
                        link.step(0.0)
                wall = time.perf_counter() - t0
                cpu[kind][0] += time.process_time() - c0
                cpu[kind][1] += proc_cpu_s(sim.pid) - s0
                rate[kind].append(block / wall)
        resends = link.stats.step_resends
    finally:
        bridge.link.listeners[:] = saved
        bridge.close()
        stop_sim(sim)
        os.sched_setaffinity(0, saved_affinity)
    c, b = statistics.median(rate["closed"]), statistics.median(rate["bare"])
    ratios = [x / y for x, y in zip(rate["closed"], rate["bare"])]
    total = block * pairs
    us = {k: [round(v / total * 1e6, 1) for v in cpu[k]] for k in cpu}
    extra_us = us["closed"][0] - us["bare"][0]
    return {"block_steps": block, "pairs": pairs, "pinned_one_core": pin,
            "closed_loop_steps_per_s": round(c, 1), "bare_lockstep_steps_per_s": round(b, 1),
            "closed_over_bare_median_pair_ratio": r4(statistics.median(ratios)),
            "bridge_throughput_cost_fraction": r4(1 - statistics.median(ratios)),
            "cpu_us_per_step": {"closed": {"bridge_process": us["closed"][0], "simulator": us["closed"][1]},
                                "bare": {"bridge_process": us["bare"][0], "simulator": us["bare"][1]}},
            "bridge_cpu_us_per_step_extra": round(extra_us, 1),
            "cpu_model_cost_fraction": r4(extra_us / (1e6 / b + extra_us)),
            "step_resends": resends}


def part_cost(args) -> dict:
    print("cost: recording a lockstep run ...", file=sys.stderr, flush=True)
    run = closed_loop_run("line", args.cost_steps, keep_all_steps=args.cost_steps + 1)
    steps_data = run["recorder"].all
    print("cost: per-step replay ...", file=sys.stderr, flush=True)
    per_step = per_step_cost(steps_data, run, args.repeats)
    print(f"  {per_step}", file=sys.stderr, flush=True)
    print("cost: closed loop vs bare lockstep ...", file=sys.stderr, flush=True)
    out = {"per_step": per_step}
    for pin in ([False, True] if args.pin == "both" else [args.pin == "on"]):
        loop = loop_throughput(args.block, args.pairs, pin)
        print(f"  {loop}", file=sys.stderr, flush=True)
        out["loop_pinned" if pin else "loop"] = loop
    out["loadavg_at_end"] = list(os.getloadavg())
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--part", choices=["accuracy", "cost", "all"], default="all")
    p.add_argument("--steps", type=int, default=36000, help="accuracy: steps per task (36000 = 1 h)")
    p.add_argument("--tasks", type=lambda s: s.split(","), default=["line", "sinusoid"],
                   help=f"accuracy: comma-separated, of {', '.join(TASKS)}")
    p.add_argument("--episodes", type=int, default=10, help="accuracy: episodes of the *_follow tasks")
    p.add_argument("--velocity-noise", type=lambda s: [float(x) for x in s.split(",")],
                   default=[0.02, 0.05, 0.1, 0.2], help="estimator.velocity_noise_m_s values to replay")
    p.add_argument("--cost-steps", type=int, default=2000, help="cost: steps recorded and replayed")
    p.add_argument("--block", type=int, default=250, help="cost loop: steps per timed block")
    p.add_argument("--pairs", type=int, default=24, help="cost loop: closed/bare block pairs")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--pin", choices=["off", "on", "both"], default="both",
                   help="cost loop: unpinned, both processes on one core, or both measurements")
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args()

    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    stamp = {"command": " ".join(["python", *sys.argv]),
             "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
             "machine": machine()}
    args.out.parent.mkdir(parents=True, exist_ok=True)

    def save() -> None:  # after every task and part: a later failure keeps what was measured
        args.out.write_text(json.dumps(results, indent=1) + "\n")

    if args.part in ("accuracy", "all"):
        old_tasks = results.get("accuracy", {}).get("tasks", {})
        for task in args.tasks:
            accuracy = part_accuracy(argparse.Namespace(**{**vars(args), "tasks": [task]}))
            accuracy["tasks"][task].update(stamp)
            old_tasks = {**old_tasks, **accuracy["tasks"]}  # a run of some tasks keeps the others
            results["accuracy"] = {**accuracy, "tasks": old_tasks}
            save()
    if args.part in ("cost", "all"):
        results["cost"] = {**part_cost(args), **stamp}
        save()
    print(json.dumps({"command": "bench_bridge", "out": str(args.out),
                      **({"accuracy": {t: {"ekf_pos_rms_m": e["online"]["position_m"]["ekf"]["rms"],
                                           "raw_held_pos_rms_m": e["online"]["position_m"]["raw_held"]["rms"],
                                           "reduction": e["online"]["position_rms_reduction"]}
                                       for t, e in results["accuracy"]["tasks"].items()}}
                         if "accuracy" in results else {}),
                      **({"cost": {"total_us": results["cost"]["per_step"]["total_us"],
                                   **{k: v["bridge_throughput_cost_fraction"]
                                      for k, v in results["cost"].items() if k.startswith("loop")}}}
                         if "cost" in results else {})}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
