#!/usr/bin/env python
"""Training throughput, side by side: our DQNE learner against Stable-Baselines3 DQN, same loop.

Both sides train over the live MAVLink lockstep loop against a real `auv-sil sim --lockstep`
subprocess (tlog off in the simulator), on configs/line.yaml, with the same learning problem:

  ours   learner.training.Learner (what `auv-sil learn --agent dqne` runs), driven episode by
         episode through `Learner.run_episode` until the step budget is reached, as shipped: its
         bridge writes learner.tlog and it writes its rerun recording part (recording.enabled
         defaults to true) like a real run does.
  sb3    stable_baselines3.DQN("MlpPolicy") on learner.gym_env.AuvPathFollowingEnv (the same
         bridge, features, reward and termination).

Matched: Q-network MLP (64, 64) ReLU, Adam lr 1e-3, gamma 0.95, batch 64, one gradient step per
env step (SB3 train_freq=1, gradient_steps=1), learning_starts 200, target copy every 200
updates, buffer 100k, torch.set_num_threads(1) for SB3 (ours updates in numpy; torch only draws
its first weights; two torch threads on a busy 2-core box made SB3 ~15x slower, which would
flatter us). Not matched, by design (each side as its users run it): ours uses the config's
`agent.preset` (default `improved`: Double DQN + Huber + grad clip 10; SB3 is plain DQN + Huber
+ clip 10, so ours does one more forward pass per update), acts with a numpy copy of the
weights, and decays epsilon per episode; SB3 decays epsilon linearly over the budget (exploration_fraction 1.0).

Figures (medians over --repeats; the rows alternate within a repeat, each in a fresh worker
process with its own simulator): env steps/s over the whole budget (`steps_per_s`) and over the
training phase only (`train_steps_per_s`: from step learning_starts to the end, the headline),
CPU time per step of the learner process (all threads) and of the simulator, and the ratio
ours / sb3. Other rows:

  --ours-no-recording  ours_no_recording: ours with recording.enabled=false (no rerun recording)
  --ours-no-tlog       ours_no_tlog: ours without the bridge's learner.tlog
  --decompose          loop_no_update: our loop with the gradient step switched off; env_only:
                       the Gymnasium env alone with random actions. learning cost per step =
                       (side's step) - (its loop), and an estimate of ours with the update
                       overlapped with the simulator's step: 1 / max(loop, learning).
  --pin                every worker and its simulator pinned to one core.

`--profile` cProfiles one extra run of ours and of sb3 and prints where a step's time goes,
grouped by part (self time); results/training.json keeps the groups, cumulative times of the
key functions and the top of the tottime listing. Writes benchmarks/results/training.json.

    /tmp/venv/bin/python benchmarks/bench_training.py --steps 3000 --repeats 5 --profile
"""

from __future__ import annotations

import argparse
import cProfile
import datetime
import io
import json
import math
import os
import platform
import pstats
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine_info import machine  # noqa: E402  (benchmarks/ is sys.path[0])

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
CONFIG = REPO / "configs" / "line.yaml"
RESULTS = REPO / "benchmarks" / "results" / "training.json"
LEARNING_STARTS = 200
WORKERS = ["ours", "ours_no_tlog", "ours_no_recording", "sb3", "loop_no_update", "env_only"]



def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def base_overrides(seed: int) -> list[str]:
    return ["trainer.kind=none", "agent.kind=dqne", f"agent.seed={seed}", f"episode.seed={seed}",
            f"agent.learning_starts={LEARNING_STARTS}", "agent.batch_size=64", "agent.train_every=1",
            "agent.hidden_sizes=[64, 64]", "agent.learning_rate=0.001", "agent.gamma=0.95",
            "agent.target_update_steps=200", "agent.replay_capacity=100000"]


# --------------------------------------------------------------------------- workers (child processes)
def proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class CpuMeter:
    """CPU time of this process (all threads) and of the simulator over a timed block."""

    def __init__(self, sim_pid: int):
        self.sim_pid = sim_pid

    def start(self) -> None:
        self.own0, self.sim0 = time.process_time(), proc_cpu_s(self.sim_pid)

    def stop(self) -> None:
        self.own, self.sim = time.process_time() - self.own0, proc_cpu_s(self.sim_pid) - self.sim0

    def per_step(self, steps: int) -> dict:
        return {"cpu_us_per_step_learner": round(self.own / steps * 1e6, 1),
                "cpu_us_per_step_sim": round(self.sim / steps * 1e6, 1)}


def pin(enabled: bool, *pids: int) -> None:
    """Pin this process and the given ones (its simulator) to one core: lockstep wake-ups stay local."""
    if enabled:
        core = {min(os.sched_getaffinity(0))}
        for pid in (0, *pids):
            os.sched_setaffinity(pid, core)


def worker_ours(steps: int, seed: int, overrides: list[str], tlog: bool, profile: str | None,
                train: bool = True, pinned: bool = False) -> dict:
    from auv_sil.config import dump_config, load_config
    from auv_sil.tlog import TlogWriter
    from learner.training import Learner

    config = load_config(CONFIG, base_overrides(seed) + overrides)
    tmp = Path(tempfile.mkdtemp(prefix="bench-training-"))
    dump_config(config, tmp / "sim.yaml")
    port = free_udp_port()
    learner = Learner(config, tmp / "run", master=f"udpin:127.0.0.1:{port}")
    if not tlog:
        learner.bridge.link.tlog.close()
        learner.bridge.link.tlog = TlogWriter(None)
    sim = subprocess.Popen([sys.executable, "-m", "auv_sil", "sim", "--config", str(tmp / "sim.yaml"),
                            "--lockstep", "--out", f"udpout:127.0.0.1:{port}", "--tlog", "",
                            "--log-level", "WARNING"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pin(pinned, sim.pid)
    agent = learner.agent
    marks: dict[str, float] = {}
    update_if_due = agent.update_if_due if train else (lambda: None)

    def timed_update_if_due():  # marks the first step of the training phase
        if agent.steps == LEARNING_STARTS and "train" not in marks:
            marks["train"] = time.perf_counter()
        return update_if_due()

    agent.update_if_due = timed_update_if_due
    prof = cProfile.Profile() if profile else None
    try:
        learner.bridge.connect()
        episode = 0
        rows = []
        cpu = CpuMeter(sim.pid)
        cpu.start()
        t0 = time.perf_counter()
        if prof:
            prof.enable()
        while agent.steps < steps:
            episode += 1
            rows.append(learner.run_episode(episode))
            learner.episode = episode
        if prof:
            prof.disable()
        t1 = time.perf_counter()
        cpu.stop()
    finally:
        learner.close()
        if sim.poll() is None:
            os.kill(sim.pid, signal.SIGINT)
            try:
                sim.wait(10)
            except subprocess.TimeoutExpired:
                os.kill(sim.pid, signal.SIGKILL)
                sim.wait()
    shutil.rmtree(tmp, ignore_errors=True)  # run dir: learner.tlog, the .rrd part
    if prof:
        prof.dump_stats(profile)
    done = agent.steps
    side = "ours" if train else "loop_no_update"
    if "recording.enabled=false" in overrides:
        side += "_no_recording"
    return {"side": side if tlog else side + "_no_tlog", "steps": done, "pinned": pinned, "episodes": episode,
            "updates": agent.updates, "wall_s": t1 - t0, "steps_per_s": done / (t1 - t0),
            "train_steps_per_s": (done - LEARNING_STARTS) / (t1 - marks["train"]), **cpu.per_step(done),
            "terminations": [r["termination"] for r in rows],
            "preset": config.agent.preset, "double_dqn": agent.cfg.double_dqn, "loss": agent.cfg.loss}


def worker_env_only(steps: int, seed: int, overrides: list[str], pinned: bool = False) -> dict:
    """The Gymnasium environment alone, random actions: the loop cost both sides share."""
    from learner.gym_env import AuvPathFollowingEnv

    env = AuvPathFollowingEnv(str(CONFIG), overrides=base_overrides(seed) + overrides)
    pin(pinned, env.sim_pid)
    env.action_space.seed(seed)
    episodes = 0
    try:
        env.reset(seed=seed)
        cpu = CpuMeter(env.sim_pid)
        cpu.start()
        t0 = time.perf_counter()
        for i in range(steps):
            if i == LEARNING_STARTS:
                t_train = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                episodes += 1
                env.reset()
        t1 = time.perf_counter()
        cpu.stop()
    finally:
        env.close()
    return {"side": "env_only", "steps": steps, "episodes": episodes, "wall_s": t1 - t0, "pinned": pinned,
            "steps_per_s": steps / (t1 - t0), "train_steps_per_s": (steps - LEARNING_STARTS) / (t1 - t_train),
            **cpu.per_step(steps)}


def worker_sb3(steps: int, seed: int, overrides: list[str], profile: str | None, pinned: bool = False) -> dict:
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback

    from learner.gym_env import AuvPathFollowingEnv

    torch.set_num_threads(1)  # two torch threads on a busy 2-core box crawl
    env = AuvPathFollowingEnv(str(CONFIG), overrides=base_overrides(seed) + overrides)
    pin(pinned, env.sim_pid)
    marks: dict[str, float] = {}

    class Clock(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == LEARNING_STARTS:
                marks["train"] = time.perf_counter()
            return True

    episodes = 0
    try:
        model = DQN("MlpPolicy", env, policy_kwargs={"net_arch": [64, 64]}, learning_rate=1e-3, gamma=0.95,
                    batch_size=64, buffer_size=100_000, learning_starts=LEARNING_STARTS, train_freq=1,
                    gradient_steps=1, target_update_interval=200, exploration_fraction=1.0,
                    exploration_initial_eps=1.0, exploration_final_eps=0.05, max_grad_norm=10,
                    seed=seed, device="cpu", verbose=0)
        prof = cProfile.Profile() if profile else None
        cpu = CpuMeter(env.sim_pid)
        cpu.start()
        t0 = time.perf_counter()
        if prof:
            prof.enable()
        model.learn(total_timesteps=steps, callback=Clock())
        if prof:
            prof.disable()
        t1 = time.perf_counter()
        cpu.stop()
        episodes = model._episode_num
    finally:
        env.close()
    if prof:
        prof.dump_stats(profile)
    return {"side": "sb3", "steps": steps, "episodes": episodes, "wall_s": t1 - t0, "pinned": pinned,
            "steps_per_s": steps / (t1 - t0), "train_steps_per_s": (steps - LEARNING_STARTS) / (t1 - marks["train"]),
            **cpu.per_step(steps), "torch_threads": torch.get_num_threads()}


def run_worker(side: str, steps: int, seed: int, overrides: list[str], profile: str | None = None,
               timeout: float = 1800, pinned: bool = False) -> dict:
    cmd = [sys.executable, __file__, "--worker", side, "--steps", str(steps), "--seed", str(seed)]
    if pinned:
        cmd.append("--pin")
    for o in overrides:
        cmd += ["--set", o]
    if profile:
        cmd += ["--profile-out", profile]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO)
    if done.returncode != 0:
        raise RuntimeError(f"worker {side} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------- profile report
GROUPS = [  # (group, path fragment or function name), first match wins
    ("torch update (agent.update: forward/backward/Adam, target copy)", ("torch/", "learner/dqn.py:update")),
    ("replay sample/add", ("learner/replay.py",)),
    ("MAVLink wait for the simulator (select)", ("select",)),
    ("MAVLink parse (pymavlink)", ("pymavlink/",)),
    ("bridge link (poll/step/send, tlog)", ("autopilot_bridge/link.py", "auv_sil/mav.py", "auv_sil/tlog.py")),
    ("EKF (filterpy + estimator)", ("filterpy/", "autopilot_bridge/estimator.py", "scipy/")),
    ("intake (telemetry plausibility)", ("autopilot_bridge/intake.py", "auv_sil/geodesy.py")),
    ("paths + guidance + features", ("autopilot_bridge/paths.py", "autopilot_bridge/guidance.py",
                                     "autopilot_bridge/features.py", "autopilot_bridge/geometry.py")),
    ("bridge observe/step (rest)", ("autopilot_bridge/bridge.py", "autopilot_bridge/safety.py",
                                    "autopilot_bridge/profiles.py")),
    ("agent acting (numpy forward)", ("learner/dqn.py",)),
    ("training loop (rest)", ("learner/training.py", "learner/credit.py", "autopilot_bridge/episodes.py")),
    ("stable-baselines3 (rest)", ("stable_baselines3/",)),
    ("rerun recording (auv_sil/recording.py + rerun)", ("auv_sil/recording.py", "rerun")),
    ("gym env wrapper", ("learner/gym_env.py", "gymnasium/")),
    ("numpy", ("numpy/",)),
]


def group_of(filename: str, name: str) -> str:
    key = f"{filename}:{name}"
    for group, fragments in GROUPS:
        if any(f in key for f in fragments):
            return group
    if filename == "~":
        if "select" in name:
            return "MAVLink wait for the simulator (select)"
        if "torch" in name or "_C." in name:
            return GROUPS[0][0]
        if "rerun" in name:
            return "rerun recording (auv_sil/recording.py + rerun)"
        return "builtins (other)"
    return "other"


def profile_report(path: str, steps: int, top: int = 25) -> dict:
    stats = pstats.Stats(path)
    total = stats.total_tt
    groups: dict[str, float] = {}
    for (filename, _line, name), (_cc, _nc, tt, _ct, _callers) in stats.stats.items():
        g = group_of(filename, name)
        groups[g] = groups.get(g, 0.0) + tt
    # cumulative time of the functions that matter, per step
    wanted = {"update": "learner/dqn.py", "step": "autopilot_bridge/bridge.py", "observe": "autopilot_bridge/bridge.py",
              "poll": "autopilot_bridge/link.py", "estimate": "autopilot_bridge/estimator.py",
              "feed": "autopilot_bridge/intake.py", "train": "stable_baselines3/dqn/dqn.py",
              "collect_rollouts": "off_policy_algorithm.py", "predict": "stable_baselines3/common/policies.py",
              "sample": "learner/replay.py", "act": "learner/dqn.py", "observe_": "learner/dqn.py"}
    cumulative = {}
    for (filename, _line, name), (_cc, nc, _tt, ct, _callers) in stats.stats.items():
        for fn, frag in wanted.items():
            if name == fn.rstrip("_") and frag in filename:
                label = f"{Path(filename).parent.name}/{Path(filename).name}:{name}"
                cumulative[label] = {"calls": nc, "cum_us_per_step": round(ct / steps * 1e6, 1)}
    buf = io.StringIO()
    pstats.Stats(path, stream=buf).sort_stats("tottime").print_stats(top)
    return {"total_s": round(total, 3), "us_per_step": round(total / steps * 1e6, 1),
            "self_time_by_part_us_per_step": {g: round(t / steps * 1e6, 1)
                                              for g, t in sorted(groups.items(), key=lambda kv: -kv[1])},
            "self_time_by_part_pct": {g: round(100 * t / total, 1)
                                      for g, t in sorted(groups.items(), key=lambda kv: -kv[1])},
            "cumulative": dict(sorted(cumulative.items(), key=lambda kv: -kv[1]["cum_us_per_step"])),
            "top_tottime": buf.getvalue().splitlines()[:top + 12]}


# --------------------------------------------------------------------------- main
def median_of(runs: list[dict], key: str) -> float:
    return round(statistics.median(r[key] for r in runs), 1)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=3000, help="env steps per run (default 3000)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="K=V",
                   help="extra config override for both sides (e.g. path.length_m=60)")
    p.add_argument("--ours-no-tlog", action="store_true", help="add the row ours_no_tlog")
    p.add_argument("--ours-no-recording", action="store_true",
                   help="add the row ours_no_recording (recording.enabled=false: no rerun recording)")
    p.add_argument("--decompose", action="store_true",
                   help="add rows loop_no_update (our loop, no gradient steps) and env_only (the gym env, "
                        "random actions): the shared loop cost, to split each side's step into loop + learning")
    p.add_argument("--pin", action="store_true", help="pin each worker and its simulator to one core")
    p.add_argument("--profile", action="store_true", help="cProfile one extra run of each side")
    p.add_argument("--no-write", action="store_true", help="do not write benchmarks/results/training.json")
    p.add_argument("--worker", choices=WORKERS, help=argparse.SUPPRESS)
    p.add_argument("--profile-out", help=argparse.SUPPRESS)
    args = p.parse_args()

    if args.worker:
        if args.worker == "sb3":
            out = worker_sb3(args.steps, args.seed, args.overrides, args.profile_out, pinned=args.pin)
        elif args.worker == "env_only":
            out = worker_env_only(args.steps, args.seed, args.overrides, pinned=args.pin)
        else:
            if args.worker == "ours_no_recording":
                args.overrides = [*args.overrides, "recording.enabled=false"]
            out = worker_ours(args.steps, args.seed, args.overrides, not args.worker.endswith("_no_tlog"),
                              args.profile_out, train=args.worker != "loop_no_update", pinned=args.pin)
        print(json.dumps(out))
        return 0

    started = datetime.datetime.now(datetime.timezone.utc)
    sides = ["ours", "sb3"] + (["ours_no_tlog"] if args.ours_no_tlog else []) + \
        (["ours_no_recording"] if args.ours_no_recording else []) + \
        (["loop_no_update", "env_only"] if args.decompose else [])
    runs: dict[str, list[dict]] = {s: [] for s in sides}
    for r in range(args.repeats):
        order = sides if r % 2 == 0 else sides[::-1]  # alternate, so drift in machine load hits both
        for side in order:
            res = run_worker(side, args.steps, args.seed + r, args.overrides, pinned=args.pin)
            runs[side].append(res)
            print(f"repeat {r + 1}/{args.repeats} {side:13s} {res['steps_per_s']:7.1f} steps/s "
                  f"(training phase {res['train_steps_per_s']:7.1f}), {res['episodes']} episodes, CPU/step "
                  f"learner {res['cpu_us_per_step_learner']:.0f} us + sim {res['cpu_us_per_step_sim']:.0f} us",
                  file=sys.stderr, flush=True)
    summary = {s: {"steps_per_s": median_of(v, "steps_per_s"), "train_steps_per_s": median_of(v, "train_steps_per_s"),
                   "cpu_us_per_step_learner": median_of(v, "cpu_us_per_step_learner"),
                   "cpu_us_per_step_sim": median_of(v, "cpu_us_per_step_sim"),
                   "all_steps_per_s": [round(x["steps_per_s"], 1) for x in v],
                   "all_train_steps_per_s": [round(x["train_steps_per_s"], 1) for x in v]}
               for s, v in runs.items()}
    ratio = summary["ours"]["train_steps_per_s"] / summary["sb3"]["train_steps_per_s"]
    ratio_all = summary["ours"]["steps_per_s"] / summary["sb3"]["steps_per_s"]
    per_repeat = [round(a["train_steps_per_s"] / b["train_steps_per_s"], 2) for a, b in zip(runs["ours"], runs["sb3"])]
    decomposition = None
    if args.decompose:
        us = {k: 1e6 / v["train_steps_per_s"] for k, v in summary.items()}
        ours_learn = us["ours"] - us["loop_no_update"]
        sb3_learn = us["sb3"] - us["env_only"]
        decomposition = {
            "us_per_step": {k: round(v, 1) for k, v in us.items()},
            "ours_learning_us_per_step": round(ours_learn, 1),
            "sb3_learning_us_per_step": round(sb3_learn, 1),
            "ours_loop_us_per_step": round(us["loop_no_update"], 1),
            "sb3_env_us_per_step": round(us["env_only"], 1),
            "estimate_ours_if_update_overlapped_sim_steps_per_s":
                round(1e6 / max(us["loop_no_update"], ours_learn), 1),
            "note": "learning = side's step minus its loop without learning; the overlap estimate is "
                    "1 / max(loop, learning): the gradient step run while the simulator computes its step",
        }
    result = {
        "benchmark": "training", "date": started.isoformat(timespec="seconds"), "machine": machine(),
        "command": "python benchmarks/bench_training.py " + " ".join(sys.argv[1:]),
        "steps": args.steps, "repeats": args.repeats, "learning_starts": LEARNING_STARTS,
        "config": str(CONFIG.relative_to(REPO)), "overrides": args.overrides,
        "matched": {"net": [64, 64], "batch": 64, "train_freq": 1, "gradient_steps": 1, "lr": 1e-3,
                    "gamma": 0.95, "target_update": 200, "buffer": 100_000, "torch_threads": 1},
        "results": summary,
        "ratio_ours_over_sb3_train_phase": round(ratio, 2),
        "ratio_ours_over_sb3_whole_budget": round(ratio_all, 2),
        "ratio_per_repeat_train_phase": per_repeat,
        "target_ratio": 1.5, "target_met": ratio >= 1.5,
        "pinned": args.pin, "decomposition": decomposition,
        "runs": runs,
    }
    if args.profile:
        tmp = Path(tempfile.mkdtemp(prefix="bench-training-prof-"))
        result["profile"] = {}
        for side in ("ours", "sb3"):
            prof_path = str(tmp / f"{side}.prof")
            res = run_worker(side, args.steps, args.seed, args.overrides, profile=prof_path, pinned=args.pin)
            result["profile"][side] = {"run": res, **profile_report(prof_path, res["steps"])}
            os.unlink(prof_path)
            print(f"\n== profile {side}: {result['profile'][side]['us_per_step']} us/step (profiled)",
                  file=sys.stderr)
            for g, t in result["profile"][side]["self_time_by_part_us_per_step"].items():
                print(f"  {t:8.1f} us  {result['profile'][side]['self_time_by_part_pct'][g]:5.1f}%  {g}", file=sys.stderr)
        shutil.rmtree(tmp, ignore_errors=True)
    line = {"command": "bench_training", "ours_train_steps_per_s": summary["ours"]["train_steps_per_s"],
            "sb3_train_steps_per_s": summary["sb3"]["train_steps_per_s"], "ratio": round(ratio, 2),
            "target_met": ratio >= 1.5, "results": None if args.no_write else str(RESULTS.relative_to(REPO))}
    if not args.no_write:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(line))
    return 0


if __name__ == "__main__":
    sys.exit(main())
