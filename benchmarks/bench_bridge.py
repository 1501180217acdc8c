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
  step-cpu  CPU per lockstep step, this tree against a copy of the tree before a change
            (--baseline DIR, e.g. `git worktree add /tmp/base HEAD`), side by side in one run:
              bridge   the learner's bridge path without sockets (in_process_cost below: parse,
                       intake + EKF, observe) on a recorded lockstep run, in worker processes
                       that import the code of one tree each, --rounds rounds in alternating
                       order, --repeats replays per worker;
              station  `auv-sil station --trainer simulated` of each tree as a subprocess, driven
                       over UDP by the learner's own StationLink in this process exactly as
                       Learner._talk_to_station does it in lockstep (10 status datagrams, wait
                       for the verdict, acknowledge the presses), --pairs pairs of
                       --station-steps-step blocks in alternating order (the fake learner sleeps
                       --learner-gap-us before each status, as the rest of a learner step would
                       take); the station's CPU from
                       /proc/PID/schedstat (ns), and its wake-ups (voluntary context switches).
              up       the whole stack, `auv-sil up --agent dqnhe --trainer simulated` (seeded)
                       from each tree, --up-rounds runs each in alternating order: the CPU per
                       step of sim, learner and station (and their sum) from /proc/PID/schedstat
                       between the end of episode 1 and the end of episode --up-episodes.
            Medians over rounds / blocks, and the median of the paired new/baseline ratios.

    /tmp/venv/bin/python benchmarks/bench_bridge.py --part all \\
        --tasks line,sinusoid,sinusoid_60,line_follow,sinusoid_follow
    /tmp/venv/bin/python benchmarks/bench_bridge.py --part accuracy --steps 6000 --tasks line
    /tmp/venv/bin/python benchmarks/bench_bridge.py --part step-cpu --baseline /tmp/base
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import shutil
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
# The code under test: this tree, or (for the step-cpu part's baseline workers) another copy.
CODE = Path(os.environ.get("AUV_SIL_BENCH_TREE") or REPO).resolve()
sys.path.insert(0, str(CODE))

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


# --------------------------------------------------------------------------- step-cpu
def worker_bridge(args) -> int:
    """--worker bridge: in_process_cost of the recorded run in --data, with this process's CODE."""
    data = json.loads(Path(args.data).read_text())  # JSON, not a pickle: reading --data runs no code
    steps_data = [[bytes.fromhex(frame) for frame in step] for step in data["steps"]]
    pre, steps_data = steps_data[0] + steps_data[1], steps_data[1:]
    run = {"overrides": data["overrides"], "begins": {int(k): tuple(pose) for k, pose in data["begins"].items()}}
    print(json.dumps({"code": str(CODE), **in_process_cost(steps_data, pre, run, args.repeats)}))
    return 0


def proc_schedstat_ns(pid: int) -> int:
    """CPU time of a process so far, ns (/proc/PID/schedstat; all its threads)."""
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        total += int((task / "schedstat").read_text().split()[0])
    return total


def proc_wakeups(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("voluntary_ctxt_switches:"):
            return int(line.split()[1])
    return 0


def _paired(new: list[float], base: list[float]) -> dict:
    ratios = [a / b for a, b in zip(new, base) if b > 0]
    return {"baseline": round(statistics.median(base), 1), "new": round(statistics.median(new), 1),
            "new_over_baseline_median_pair_ratio": r4(statistics.median(ratios)) if ratios else None}


def step_cpu_bridge(args, trees: dict[str, Path]) -> dict:
    import tempfile

    print("step-cpu: recording a lockstep run ...", file=sys.stderr, flush=True)
    run = closed_loop_run("line", args.cost_steps, keep_all_steps=args.cost_steps + 1)
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump({"steps": [[frame.hex() for frame in step] for step in run["recorder"].all],
                   "overrides": run["overrides"],
                   "begins": {str(k): [float(x) for x in pose] for k, pose in run["begins"].items()}}, f)
        data = f.name
    per: dict[str, list[dict]] = {name: [] for name in trees}
    try:
        for rnd in range(args.rounds):
            for name in (list(trees) if rnd % 2 == 0 else list(trees)[::-1]):
                env = {**os.environ, "AUV_SIL_BENCH_TREE": str(trees[name])}
                done = subprocess.run([sys.executable, __file__, "--worker", "bridge", "--data", data,
                                       "--repeats", str(args.repeats)], env=env, capture_output=True,
                                      text=True, check=True)
                result = json.loads(done.stdout.strip().splitlines()[-1])
                assert Path(result.pop("code")) == trees[name].resolve(), "worker imported the wrong tree"
                per[name].append(result)
                print(f"  bridge round {rnd} {name}: {result}", file=sys.stderr, flush=True)
    finally:
        os.unlink(data)
    out = {"steps_replayed": args.cost_steps, "rounds": args.rounds, "repeats_per_worker": args.repeats,
           "cpu_us_per_step": {}}
    for key in per["new"][0]:
        out["cpu_us_per_step"][key] = _paired([r[key] for r in per["new"]], [r[key] for r in per["baseline"]])
    return out


class _FakeLearner:
    """The learner's side of the station wire, as Learner._talk_to_station drives it in lockstep."""

    def __init__(self, config, port: int, log_path: Path):
        from learner.station_link import StationLink

        self.link = StationLink(config.trainer, f"udpin:127.0.0.1:{port}", config.link.system_id,
                                config.link.component_id, log_path)
        self.config = config
        self.rng = np.random.default_rng(7)
        self.epoch_ms = 0
        self.episode = 0
        self.step_in_episode = 0
        self.transition = 0
        self.missed = 0
        self.d = 0.0

    def step(self, episode_steps: int, gap_s: float = 0.0) -> None:
        if gap_s > 0:  # the rest of the learner's step (bridge, agent, recording) before the status
            time.sleep(gap_s)
        if self.step_in_episode == 0 or self.step_in_episode >= episode_steps:
            self.episode += 1
            self.step_in_episode = 0
            self.epoch_ms += 100 * (episode_steps + 10)
            self.d = float(self.rng.uniform(-15.0, 15.0))
        self.step_in_episode += 1
        self.transition += 1
        k = self.step_in_episode
        rudder = math.radians(float(self.rng.choice((-20, -10, 0, 10, 20))))
        self.d = 0.97 * self.d + float(self.rng.normal(0.0, 0.3))
        course_error = float(self.rng.normal(0.0, 0.3))
        stamp = self.epoch_ms + 100 * k
        link = self.link
        link.status(stamp, {"EPISODE": self.episode, "STEP": k, "EPSILON": 0.5, "D": self.d,
                            "C": 0.1, "C_D": 0.1 + course_error, "CRS_ERR": course_error,
                            "RUDDER": rudder, "REWARD": -0.9 * abs(course_error), "LOSS": 0.01})
        if not link.wait_verdict(stamp, self.config.trainer.sync_timeout_s):
            self.missed += 1
        for reward in link.pending:
            link.resolve(reward, self.transition, [(self.transition, 1.0)], k, self.episode)
        link.pending = []

    def close(self) -> None:
        self.link.close()


def step_cpu_station(args, trees: dict[str, Path]) -> dict:
    import tempfile

    config = load_config(CONFIG, [])
    tmp = Path(tempfile.mkdtemp(prefix="bench_station_"))
    procs: dict[str, subprocess.Popen] = {}
    learners: dict[str, _FakeLearner] = {}
    cpu = {name: [] for name in trees}
    wakeups = {name: [] for name in trees}
    learner_cpu = {name: [] for name in trees}
    try:
        for name, tree in trees.items():
            port = free_port()
            learners[name] = _FakeLearner(config, port, tmp / f"{name}_feedback.jsonl")
            procs[name] = subprocess.Popen(
                [sys.executable, "-m", "auv_sil", "station", "--config", str(CONFIG), "--trainer", "simulated",
                 "--learner", f"udpout:127.0.0.1:{port}"], cwd=tree,
                env={**os.environ, "PYTHONPATH": str(tree)}, stdout=subprocess.PIPE,
                stderr=open(tmp / f"{name}_station.log", "w"), text=True)
        for name, fake in learners.items():
            if not fake.link.wait_heard(30.0):
                raise RuntimeError(f"station {name} not heard")
            for _ in range(200):  # warm-up
                fake.step(args.episode_steps)
        for pair in range(args.pairs):
            for name in (list(trees) if pair % 2 == 0 else list(trees)[::-1]):
                fake, pid = learners[name], procs[name].pid
                fake.link.poll(0.0)  # read the heartbeats of the idle block: the station is not "silent"
                c0, w0, l0 = proc_schedstat_ns(pid), proc_wakeups(pid), time.process_time()
                for _ in range(args.station_steps):
                    fake.step(args.episode_steps, args.learner_gap_us * 1e-6)
                n = args.station_steps
                cpu[name].append((proc_schedstat_ns(pid) - c0) / n / 1000.0)
                wakeups[name].append((proc_wakeups(pid) - w0) / n)
                learner_cpu[name].append((time.process_time() - l0) / n * 1e6)
            print(f"  station pair {pair}: " + ", ".join(f"{k} {v[-1]:.1f} us/step" for k, v in cpu.items()),
                  file=sys.stderr, flush=True)
    finally:
        summaries = {}
        for name, proc in procs.items():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
            try:
                stdout, _ = proc.communicate(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                stdout, _ = proc.communicate()
            lines = [line for line in (stdout or "").splitlines() if line.startswith("{")]
            summaries[name] = json.loads(lines[-1]) if lines else None
        for fake in learners.values():
            fake.close()
    logs = {name: [{k: v for k, v in json.loads(line).items() if k != "wall_time"}
                   for line in (tmp / f"{name}_feedback.jsonl").read_text().splitlines()] for name in trees}
    shutil.rmtree(tmp, ignore_errors=True)
    # The same answers: the two feedback logs (what the learner credited, from which press) and
    # the oracle's statistics. (Link state differs: the station not driven goes quiet.)
    same = logs["new"] == logs["baseline"] and bool(logs["new"]) and \
        (summaries.get("new") or {}).get("oracle") == (summaries.get("baseline") or {}).get("oracle")
    return {"steps_per_block": args.station_steps, "pairs": args.pairs,
            "learner_gap_us": args.learner_gap_us,
            "station_cpu_us_per_step": _paired(cpu["new"], cpu["baseline"]),
            "station_wakeups_per_step": _paired(wakeups["new"], wakeups["baseline"]),
            "fake_learner_cpu_us_per_step": _paired(learner_cpu["new"], learner_cpu["baseline"]),
            "verdicts_missed": {k: f.missed for k, f in learners.items()},
            "same_feedback_and_oracle_stats": same,
            "station_summaries": summaries}


def _children(pid: int) -> dict[str, int]:
    """{command name: pid} of the `auv-sil up` process's children (python -m auv_sil NAME ...)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) != pid:
                continue
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if len(argv) > 3 and argv[1:3] == [b"-m", b"auv_sil"]:
            out[argv[3].decode()] = int(d.name)
    return out


def up_run(tree: Path, episodes: int, tmp: Path) -> dict:
    """One seeded `auv-sil up --trainer simulated` (DQNHE, line) from `tree`; the CPU per step of
    each process between the end of episode 1 (start-up excluded) and the end of the last one,
    from /proc/PID/schedstat sampled when metrics.csv gains a row."""
    run_dir = tmp / f"up_{tree.name}_{time.monotonic_ns()}"
    cmd = [sys.executable, "-m", "auv_sil", "up", "--config", str(CONFIG), "--agent", "dqnhe",
           "--trainer", "simulated", "--episodes", str(episodes), "--run-dir", str(run_dir),
           "--gcs-port", str(free_port()), "--set", "agent.seed=3", "--set", "episode.seed=3",
           "--set", "trainer.seed=3"]
    proc = subprocess.Popen(cmd, cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)},
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    metrics = run_dir / "metrics.csv"
    marks: dict[int, dict[str, int]] = {}  # metrics rows -> {process: CPU ns} when they appeared
    kids: dict[str, int] = {}
    try:
        while proc.poll() is None:
            if len(kids) < 3:
                kids = _children(proc.pid)
            try:
                rows = max(0, len(metrics.read_text().splitlines()) - 1)
            except OSError:
                rows = 0
            if rows and rows not in marks:
                try:
                    marks[rows] = {name: proc_schedstat_ns(pid) for name, pid in kids.items()}
                except OSError:  # a child exited
                    pass
            time.sleep(0.01)
        stdout = proc.communicate()[0]
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.wait(30)
    import csv

    with open(metrics) as f:
        table = list(csv.DictReader(f))
    first, last = min(marks), max(marks)
    steps = sum(int(r["steps"]) for r in table[first:last])
    us = {name: (marks[last][name] - marks[first][name]) / steps / 1000.0
          for name in ("sim", "learn", "station")}
    us["sum"] = sum(us.values())
    summary = json.loads(stdout.strip().splitlines()[-1])
    shutil.rmtree(run_dir, ignore_errors=True)
    return {"us_per_step": us, "steps_measured": steps, "episodes_measured": f"{first + 1}-{last}",
            "metrics": [{k: v for k, v in r.items() if k not in ("wall_s", "steps_per_s")} for r in table],
            "verdicts_missed": summary["learner"]["verdicts_missed"],
            "steps_per_s": round(steps / sum(float(r["wall_s"]) for r in table[first:last]), 1)}


def step_cpu_up(args, trees: dict[str, Path]) -> dict:
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix="bench_up_"))
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    try:
        for rnd in range(args.up_rounds):
            for name in (list(trees) if rnd % 2 == 0 else list(trees)[::-1]):
                run = up_run(trees[name], args.up_episodes, tmp)
                runs[name].append(run)
                print(f"  up round {rnd} {name}: " + ", ".join(f"{k} {v:.0f}" for k, v in run["us_per_step"].items())
                      + f" us/step ({run['steps_per_s']} steps/s)", file=sys.stderr, flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out = {"episodes": args.up_episodes, "rounds": args.up_rounds,
           "steps_measured_per_run": runs["new"][0]["steps_measured"],
           "cpu_us_per_step": {k: _paired([r["us_per_step"][k] for r in runs["new"]],
                                          [r["us_per_step"][k] for r in runs["baseline"]])
                               for k in ("sim", "learn", "station", "sum")},
           "steps_per_s": _paired([r["steps_per_s"] for r in runs["new"]], [r["steps_per_s"] for r in runs["baseline"]]),
           "verdicts_missed": {k: [r["verdicts_missed"] for r in v] for k, v in runs.items()},
           "each_tree_the_same_run_after_run": all(r["metrics"] == v[0]["metrics"] for v in runs.values() for r in v),
           "same_metrics_in_both_trees": runs["new"][0]["metrics"] == runs["baseline"][0]["metrics"]}
    return out


def part_step_cpu(args) -> dict:
    if args.baseline is None:
        raise SystemExit("--part step-cpu needs --baseline DIR (a copy of the tree to compare with)")
    trees = {"baseline": args.baseline.resolve(), "new": CODE}
    out = {"baseline": str(trees["baseline"]), "new": str(trees["new"])}
    if args.what in ("bridge", "all"):
        out["bridge"] = step_cpu_bridge(args, trees)
        print(f"  bridge: {out['bridge']['cpu_us_per_step']}", file=sys.stderr, flush=True)
    if args.what in ("station", "all"):
        out["station"] = step_cpu_station(args, trees)
        print(f"  station: {out['station']['station_cpu_us_per_step']}", file=sys.stderr, flush=True)
    if args.what in ("up", "all"):
        out["up"] = step_cpu_up(args, trees)
        print(f"  up: {out['up']['cpu_us_per_step']}", file=sys.stderr, flush=True)
    out["loadavg_at_end"] = list(os.getloadavg())
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--part", choices=["accuracy", "cost", "all", "step-cpu"], default="all")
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
    p.add_argument("--baseline", type=Path, help="step-cpu: the tree to compare with")
    p.add_argument("--what", choices=["bridge", "station", "up", "all"], default="all",
                   help="step-cpu: which part")
    p.add_argument("--up-rounds", type=int, default=3, help="step-cpu up: runs per tree")
    p.add_argument("--up-episodes", type=int, default=4, help="step-cpu up: episodes per run (the first is not timed)")
    p.add_argument("--rounds", type=int, default=6, help="step-cpu bridge: worker rounds per tree")
    p.add_argument("--station-steps", type=int, default=1000, help="step-cpu station: steps per block")
    p.add_argument("--episode-steps", type=int, default=1000, help="step-cpu station: steps per episode")
    p.add_argument("--learner-gap-us", type=float, default=2000.0,
                   help="step-cpu station: the fake learner sleeps this long before each status "
                        "(the rest of a learner step; 0: back to back)")
    p.add_argument("--worker", choices=["bridge"], help=argparse.SUPPRESS)
    p.add_argument("--data", help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args()
    if args.worker == "bridge":
        return worker_bridge(args)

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
    if args.part == "step-cpu":
        results["step_cpu"] = {**part_step_cpu(args), **stamp}
        save()
        print(json.dumps({"command": "bench_bridge", "out": str(args.out), "step_cpu": {
            k: v.get("cpu_us_per_step", v.get("station_cpu_us_per_step"))
            for k, v in results["step_cpu"].items() if k in ("bridge", "station", "up")}}))
        return 0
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
