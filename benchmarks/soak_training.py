#!/usr/bin/env python
"""Soak: a long lockstep training run of the whole stack with recording on; memory, fds, threads.

Starts the stack as users do,

    auv-sil up --config configs/line.yaml --agent dqnhe --trainer simulated --episodes 1000000000 --run-dir DIR

(lockstep is `up`'s default with a simulated trainer; the rerun recording and both tlogs are on by
default), finds its three children (sim, learner, station) by PID, and every --sample-every-s
seconds samples for each of them and for `up` itself: RSS, open fds (/proc/PID/fd), threads,
CPU time; plus the learner's training step count (the sum of the `steps` column of the run's
metrics.csv, i.e. completed episodes) and the size of the recording parts (recording.*.rrd) and
the tlogs. When the step count reaches --steps it sends SIGINT to `up` (which stops the learner,
it checkpoints, then the others) and waits for all four processes to exit; stragglers are killed
by PID.

Reported per process: RSS at the first sample after the replay buffer is full
(agent.replay_capacity transitions, default 100 000; every training step stores one) and at the
end, the growth between them in % (target < 10 %) and as a slope per 1e5 steps (least squares
over the samples after the fill); fd and thread counts min/max after the fill (target: constant;
the fd targets and thread names that differ between the fill sample and the end are listed);
wall time, steps/s, disk used by the recording. Writes benchmarks/results/soak.json.

    /tmp/venv/bin/python benchmarks/soak_training.py                      # 1e6 steps (~1 h)  
    /tmp/venv/bin/python benchmarks/soak_training.py --steps 30000 --set agent.replay_capacity=10000 \\
        --sample-every-s 10 --out benchmarks/results/soak_validation.json   # short validation

The run directory (--run-dir, new or empty; default a temporary directory) holds the recording,
the tlogs, the logs and the checkpoint, and is deleted at the end unless --keep; at ~1e6 steps it is GBs: put it on a disk with room with --run-dir. The free space is
checked before the start (refused below 2x the projection) and during the run (stopped early,
with a message, if the measured rate would fill the disk).
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine_info import machine  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from auv_sil_cli.launcher import last_json  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "soak.json"
ROLES = ("sim", "learner", "station")
SUBCOMMAND_ROLE = {"sim": "sim", "learn": "learner", "station": "station"}
# Disk per training step of the run directory (recording parts, tlogs, human_feedback.jsonl), for
# the up-front check only (the run re-projects from the measured rate). The validation runs measured
# 1740-2100 B/step (benchmarks/README.md); this leaves a margin.
DEFAULT_BYTES_PER_STEP = 2500.0
EPISODES = 1_000_000_000  # "forever": the run is bounded by --steps


# ----------------------------------------------------------------------------- helpers
def git_commit() -> str | None:
    """The commit of HEAD, read from .git without running git (None if not readable)."""
    git = REPO / ".git"
    try:
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref: "):
            return head
        ref = head[5:]
        if (git / ref).exists():
            return (git / ref).read_text().strip()
        for line in (git / "packed-refs").read_text().splitlines():
            if line.endswith(" " + ref):
                return line.split()[0]
    except OSError:
        pass
    return None


def auv_sil_command() -> list[str]:
    """The `auv-sil` console script of this venv (what users type), else `python -m auv_sil`."""
    script = Path(sys.executable).parent / "auv-sil"
    return [str(script)] if script.exists() else [sys.executable, "-m", "auv_sil"]


class MetricsTail:
    """Incremental reader of the learner's metrics.csv: completed episodes and their steps."""

    def __init__(self, path: Path):
        self.path, self.offset, self.header, self.episodes, self.steps, self.buf = path, 0, None, 0, 0, ""

    def poll(self) -> int:
        try:
            with open(self.path, newline="") as f:
                f.seek(self.offset)
                data = f.read()
                self.offset = f.tell()
        except FileNotFoundError:
            return self.steps
        self.buf += data
        *lines, self.buf = self.buf.split("\n")  # keep a partly written last line for later
        for line in lines:
            if not line.strip():
                continue
            row = next(csv.reader([line]))
            if self.header is None:
                self.header = row
                continue
            self.episodes += 1
            self.steps += int(row[self.header.index("steps")])
        return self.steps


def fd_kinds(pid: int) -> Counter:
    """What the process's fds point at: file paths, and 'socket' / 'pipe' / 'anon_inode:...' kinds."""
    kinds: Counter = Counter()
    try:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            kinds[target.split(":[")[0] if ":[" in target else target] += 1
    except OSError:
        pass
    return kinds


def thread_names(pid: int) -> Counter:
    names: Counter = Counter()
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            try:
                names[Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()] += 1
            except OSError:
                continue
    except OSError:
        pass
    return names


def counter_diff(a: Counter, b: Counter) -> dict[str, int]:
    """b - a per key, only the keys that differ."""
    return {k: b.get(k, 0) - a.get(k, 0) for k in sorted(set(a) | set(b)) if a.get(k, 0) != b.get(k, 0)}


def disk_files(run_dir: Path) -> dict[str, int]:
    """Bytes of the recording parts and tlogs in the run directory, and of the whole directory."""
    out = {"rrd": 0, "tlog": 0, "run_dir": 0}
    for root, _dirs, files in os.walk(run_dir):
        for name in files:
            try:
                size = os.stat(os.path.join(root, name)).st_size
            except OSError:
                continue
            out["run_dir"] += size
            if name.endswith(".rrd"):
                out["rrd"] += size
            elif name.endswith(".tlog"):
                out["tlog"] += size
    return out


def proc_sample(proc: psutil.Process) -> dict[str, Any] | None:
    try:
        with proc.oneshot():
            cpu = proc.cpu_times()
            return {"rss_mb": proc.memory_info().rss / 2**20, "fds": proc.num_fds(),
                    "threads": proc.num_threads(), "cpu_s": cpu.user + cpu.system}
    except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
        return None


def find_children(up: psutil.Process) -> dict[str, psutil.Process]:
    found = {}
    try:
        children = up.children()
    except psutil.NoSuchProcess:
        return found
    for child in children:
        try:
            cmd = child.cmdline()
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            continue
        if "auv_sil" in cmd and cmd.index("auv_sil") + 1 < len(cmd):
            role = SUBCOMMAND_ROLE.get(cmd[cmd.index("auv_sil") + 1])
            if role:
                found[role] = child
    return found


def stop_all(up: subprocess.Popen, children: dict[str, psutil.Process], timeout_s: float) -> dict[str, str]:
    """SIGINT to `up` (it stops its children in order), wait; then kill by PID what is left."""
    how = {}
    if up.poll() is None:
        up.send_signal(signal.SIGINT)
    try:
        up.wait(timeout_s)
        how["up"] = f"exited {up.returncode}"
    except subprocess.TimeoutExpired:
        how["up"] = "killed (no exit within timeout)"
        up.kill()
        up.wait()
    for role, proc in children.items():
        try:
            proc.wait(5)
            how.setdefault(role, "exited")
        except psutil.TimeoutExpired:
            how[role] = "killed by the soak script"
            try:
                proc.kill()
                proc.wait(5)
            except psutil.NoSuchProcess:
                pass
        except psutil.NoSuchProcess:
            how.setdefault(role, "exited")
    return how


def alive(pid: int) -> bool:
    """The process exists and is not a zombie (the PID could be reused only after it was reaped)."""
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def slope_per_1e5(points: list[tuple[int, float]]) -> float:
    """Least-squares slope of value against step, per 1e5 steps."""
    if len(points) < 2:
        return math.nan
    n = len(points)
    mx = sum(p[0] for p in points) / n
    my = sum(p[1] for p in points) / n
    sxx = sum((p[0] - mx) ** 2 for p in points)
    if sxx == 0:
        return math.nan
    return sum((p[0] - mx) * (p[1] - my) for p in points) / sxx * 1e5


# ----------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000, help="training steps (default 1e6)")
    parser.add_argument("--sample-every-s", type=float, default=30.0, help="sample period, s (default 30)")
    parser.add_argument("--config", default="configs/line.yaml")
    parser.add_argument("--agent", default="dqnhe", choices=["dqne", "dqnh", "dqnhe"])
    parser.add_argument("--trainer", default="simulated", choices=["simulated", "none"])
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="K=V",
                        help="config override passed to `auv-sil up` (e.g. agent.replay_capacity=10000)")
    parser.add_argument("--run-dir", type=Path, help="run directory: new or empty (default: a temporary "
                        "directory under $TMPDIR); deleted at the end unless --keep")
    parser.add_argument("--keep", action="store_true", help="keep the run directory (recording, logs, checkpoint)")
    parser.add_argument("--bytes-per-step", type=float, default=DEFAULT_BYTES_PER_STEP,
                        help=f"disk per step for the up-front free-space check (default {DEFAULT_BYTES_PER_STEP:g})")
    parser.add_argument("--stop-timeout-s", type=float, default=90.0, help="wait this long for `up` to stop")
    parser.add_argument("--out", type=Path, default=RESULTS, help=f"JSON results (default {RESULTS})")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.sample_every_s <= 0:
        parser.error("need --steps >= 1 and --sample-every-s > 0")

    from auv_sil.config import ConfigError, load_config

    try:
        config = load_config(args.config, args.overrides + [f"agent.kind={args.agent}"])
    except ConfigError as err:
        print(f"soak: {err}", file=sys.stderr)
        return 2
    capacity = config.agent.replay_capacity
    if not config.recording.enabled:
        print("soak: warning: recording.enabled is false; this soak is meant to run with recording on",
              file=sys.stderr)
    if capacity >= args.steps:
        print(f"soak: warning: the replay buffer ({capacity}) does not fill within --steps {args.steps}: "
              "no growth figures", file=sys.stderr)

    temp = args.run_dir is None
    if temp:
        run_dir = Path(tempfile.mkdtemp(prefix="soak_training_"))
    else:
        run_dir = args.run_dir.resolve()
        if run_dir.exists() and any(run_dir.iterdir()):
            print(f"soak: --run-dir {run_dir} exists and is not empty: give a fresh directory", file=sys.stderr)
            return 2
        run_dir.mkdir(parents=True, exist_ok=True)
    projected = args.steps * args.bytes_per_step
    free = shutil.disk_usage(run_dir).free
    if free < 2 * projected:
        print(f"soak: refusing to start: {free / 2**30:.1f} GiB free at {run_dir}, the recording of "
              f"{args.steps} steps is projected at {projected / 2**30:.1f} GiB ({args.bytes_per_step:g} B/step) "
              f"and 2x that is wanted; point --run-dir at a disk with room or lower --steps", file=sys.stderr)
        shutil.rmtree(run_dir, ignore_errors=True)  # we created it, or it was empty
        return 2

    cmd = [*auv_sil_command(), "up", "--config", args.config, "--agent", args.agent, "--trainer", args.trainer,
           "--episodes", str(EPISODES), "--run-dir", str(run_dir), *[a for o in args.overrides for a in ("--set", o)]]
    (run_dir / "logs").mkdir(exist_ok=True)
    up_out_path = run_dir / "logs" / "up.out"  # `up`'s own output; the children log beside it
    stop_reason = None

    def on_signal(signum: int, frame: Any) -> None:
        nonlocal stop_reason
        stop_reason = stop_reason or f"signal {signal.Signals(signum).name}"

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    started = datetime.datetime.now().astimezone()
    info = machine(with_load=True)
    print(f"soak: {' '.join(cmd)}", flush=True)
    print(f"soak: run dir {run_dir}; replay capacity {capacity}; {free / 2**30:.0f} GiB free, "
          f"projected {projected / 2**30:.2f} GiB", flush=True)
    samples: list[dict[str, Any]] = []
    procs: dict[str, psutil.Process] = {}
    pids: dict[str, int] = {}
    fd_at: dict[str, dict[str, Counter]] = {"fill": {}, "end": {}}
    threads_at: dict[str, dict[str, Counter]] = {"fill": {}, "end": {}}
    fill_index = None
    metrics = MetricsTail(run_dir / "metrics.csv")
    t0 = time.monotonic()
    how_stopped: dict[str, str] = {}
    with open(up_out_path, "w") as up_out:
        # own session: a Ctrl-C in the terminal reaches this script only; `up` gets a SIGINT from us
        up = subprocess.Popen(cmd, cwd=REPO, stdout=up_out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                              start_new_session=True)
    all_procs: dict[str, psutil.Process] = {}
    try:
        up_ps = psutil.Process(up.pid)
        pids["up"] = up.pid
        deadline = time.monotonic() + 180
        while len(procs) < len(ROLES) - (args.trainer == "none") and stop_reason is None:
            procs.update({r: p for r, p in find_children(up_ps).items() if r not in procs})
            if up.poll() is not None:
                stop_reason = f"`up` exited with code {up.returncode} while starting"
            elif time.monotonic() > deadline:
                stop_reason = f"not all children seen within 180 s (found {sorted(procs)})"
            time.sleep(0.2)
        pids.update({r: p.pid for r, p in procs.items()})
        if stop_reason is None:
            print("soak: pids " + ", ".join(f"{r} {p}" for r, p in pids.items()), flush=True)
            roles = [r for r in ROLES if r in procs]
            print(f"{'wall s':>7} {'steps':>8} {'st/s':>5} | " + " | ".join(f"{r[:7]:>7} MB fd thr" for r in roles)
                  + f" | {'rrd MB':>7} {'tlog MB':>7}", flush=True)
        last_sample_t = -math.inf
        all_procs = {"up": up_ps, **procs}
        while stop_reason is None:
            now = time.monotonic()
            steps = metrics.poll()
            done = steps >= args.steps
            if now - last_sample_t >= args.sample_every_s or done:
                last_sample_t = now
                sample: dict[str, Any] = {"wall_s": round(now - t0, 2), "steps": steps, "episodes": metrics.episodes,
                                          "disk": disk_files(run_dir), "procs": {}}
                for role, proc in all_procs.items():
                    sample["procs"][role] = proc_sample(proc)
                if samples and steps > samples[-1]["steps"]:
                    sample["steps_per_s"] = round((steps - samples[-1]["steps"]) / (now - t0 - samples[-1]["wall_s"]), 1)
                samples.append(sample)
                if fill_index is None and steps >= capacity:
                    fill_index = len(samples) - 1
                    fd_at["fill"] = {r: fd_kinds(p.pid) for r, p in all_procs.items()}
                    threads_at["fill"] = {r: thread_names(p.pid) for r, p in all_procs.items()}
                cols = []
                for role in ROLES:
                    s = sample["procs"].get(role)
                    if role in procs:
                        cols.append(f"{s['rss_mb']:7.1f}    {s['fds']:3d} {s['threads']:3d}" if s else f"{'gone':>18}")
                print(f"{sample['wall_s']:7.0f} {steps:8d} {sample.get('steps_per_s', 0):5.0f} | " + " | ".join(cols)
                      + f" | {sample['disk']['rrd'] / 2**20:7.1f} {sample['disk']['tlog'] / 2**20:7.1f}"
                      + ("  <- replay buffer full" if fill_index == len(samples) - 1 else ""), flush=True)
                # the disk, re-projected from the measured rate
                used = sample["disk"]["run_dir"]
                if steps > min(capacity, args.steps) // 4 and steps > 0:
                    need = used / steps * (args.steps - steps)
                    if shutil.disk_usage(run_dir).free < 1.2 * need:
                        stop_reason = (f"disk: {shutil.disk_usage(run_dir).free / 2**30:.1f} GiB free, "
                                       f"{need / 2**30:.1f} GiB more needed at {used / steps:.0f} B/step")
            if done:
                stop_reason = stop_reason or "steps reached"
                break
            if up.poll() is not None:
                stop_reason = f"`up` exited by itself with code {up.returncode}"
                break
            dead = [r for r, p in procs.items() if not alive(p.pid)]
            if dead:
                stop_reason = f"{', '.join(dead)} exited during the run"
                break
            time.sleep(min(1.0, args.sample_every_s))
    finally:
        fd_at["end"] = {r: fd_kinds(p.pid) for r, p in all_procs.items()}
        threads_at["end"] = {r: thread_names(p.pid) for r, p in all_procs.items()}
        print(f"soak: stopping ({stop_reason}): SIGINT to up (pid {up.pid})", flush=True)
        stop_wall = time.monotonic() - t0
        how_stopped = stop_all(up, procs, args.stop_timeout_s)
        for s, handler in previous.items():
            signal.signal(s, handler)
    wall = time.monotonic() - t0
    leftovers = [f"{r} {p}" for r, p in pids.items() if alive(p)]
    up_text = up_out_path.read_text(errors="replace") if up_out_path.exists() else ""
    up_summary = last_json(up_text)
    final_disk = disk_files(run_dir)
    learner_summary = (up_summary or {}).get("learner") or {}

    # ------------------------------------------------------------------- the report
    result: dict[str, Any] = {
        "benchmark": "soak_training", "date": started.isoformat(timespec="seconds"), "machine": info,
        "loadavg_at_end": list(os.getloadavg()), "git_commit": git_commit(),
        "command": " ".join([Path(sys.executable).name, *sys.argv]), "up_command": " ".join(cmd),
        "target_steps": args.steps, "replay_capacity": capacity, "sample_every_s": args.sample_every_s,
        "overrides": args.overrides, "stop_reason": stop_reason, "how_stopped": how_stopped,
        "left_running": leftovers, "pids": pids,
        "steps_done": learner_summary.get("steps", samples[-1]["steps"] if samples else 0),
        "steps_at_last_sample": samples[-1]["steps"] if samples else 0,
        "episodes_done": learner_summary.get("episodes_done", metrics.episodes),
        "wall_s": round(wall, 1), "wall_to_stop_request_s": round(stop_wall, 1),
        "disk_bytes": final_disk, "disk_bytes_per_step": None, "passed": None,
    }
    if samples and samples[-1]["steps"]:
        last = samples[-1]
        first_moving = next((s for s in samples if s["steps"] > 0), last)
        result["steps_per_s_overall"] = round(last["steps"] / last["wall_s"], 1)  # startup included
        span = last["wall_s"] - first_moving["wall_s"]  # from the end of the first episode
        result["steps_per_s_training"] = round((last["steps"] - first_moving["steps"]) / span, 1) if span > 0 else None
        result["disk_bytes_per_step"] = round(final_disk["run_dir"] / max(1, result["steps_done"]), 1)
        result["projected_disk_gib_for_target"] = round(result["disk_bytes_per_step"] * args.steps / 2**30, 2)
        if fill_index is not None:
            fill = samples[fill_index]
            after = samples[fill_index:]
            span = last["wall_s"] - fill["wall_s"]
            result["steps_per_s_after_fill"] = round((last["steps"] - fill["steps"]) / span, 1) if span > 0 else None
            per_proc = {}
            passed = True
            for role in [*procs, "up"]:
                whole = [v for v in (s["procs"].get(role) for s in samples) if v is not None]
                series = [s["procs"].get(role) for s in after]
                series = [(s["steps"], v) for s, v in zip(after, series) if v is not None]
                if not series:
                    continue
                r0, r1 = series[0][1]["rss_mb"], series[-1][1]["rss_mb"]
                fds = [v["fds"] for _, v in series]
                thr = [v["threads"] for _, v in series]
                growth = (r1 - r0) / r0 * 100
                slope = slope_per_1e5([(st, v["rss_mb"]) for st, v in series])
                ok_rss = growth < 10.0
                ok_fds = max(fds) == min(fds)
                ok_thr = max(thr) == min(thr)
                per_proc[role] = {
                    "rss_at_fill_mb": round(r0, 2), "rss_end_mb": round(r1, 2), "rss_growth_pct": round(growth, 2),
                    "rss_peak_after_fill_mb": round(max(v["rss_mb"] for _, v in series), 2),
                    "rss_slope_mb_per_1e5_steps": round(slope, 3),
                    "rss_slope_pct_per_1e5_steps": round(slope / r0 * 100, 2),
                    "fds_all_samples": [min(v["fds"] for v in whole), max(v["fds"] for v in whole)],
                    "threads_all_samples": [min(v["threads"] for v in whole), max(v["threads"] for v in whole)],
                    "fds_min": min(fds), "fds_max": max(fds), "threads_min": min(thr), "threads_max": max(thr),
                    "fds_changed_fill_to_end": counter_diff(fd_at["fill"].get(role, Counter()),
                                                            fd_at["end"].get(role, Counter())),
                    "threads_changed_fill_to_end": counter_diff(threads_at["fill"].get(role, Counter()),
                                                                threads_at["end"].get(role, Counter())),
                    "rss_ok": ok_rss, "fds_ok": ok_fds, "threads_ok": ok_thr,
                }
                passed = passed and ok_rss and ok_fds and ok_thr
            result["fill_sample"] = {"steps": fill["steps"], "wall_s": fill["wall_s"]}
            result["per_process"] = per_proc
            result["passed"] = passed if stop_reason == "steps reached" else None  # no verdict on a cut run
        result["first_moving_sample_wall_s"] = first_moving["wall_s"]
    result["up_summary"] = up_summary
    result["samples"] = samples

    print()
    print(f"soak: {result['steps_done']} steps ({result['episodes_done']} episodes) in {wall:.0f} s "
          f"({result.get('steps_per_s_overall', 0):.0f} steps/s with the startup, "
          f"{result.get('steps_per_s_training') or 0:.0f} from the first episode's end, "
          f"{result.get('steps_per_s_after_fill') or 0:.0f} after the buffer filled); stopped: {stop_reason}")
    if result.get("per_process"):
        fs = result["fill_sample"]
        print(f"replay buffer ({capacity}) full at the sample at {fs['steps']} steps, {fs['wall_s']:.0f} s")
        print(f"{'process':>8} {'RSS@fill':>9} {'RSS end':>8} {'growth':>7} {'MB/1e5 st':>9} "
              f"{'fds':>7} {'threads':>7}  verdict")
        for role, p in result["per_process"].items():
            verdict = "ok" if p["rss_ok"] and p["fds_ok"] and p["threads_ok"] else "FAIL " + ",".join(
                k for k in ("rss", "fds", "threads") if not p[f"{k}_ok"])
            print(f"{role:>8} {p['rss_at_fill_mb']:9.1f} {p['rss_end_mb']:8.1f} {p['rss_growth_pct']:+6.2f}% "
                  f"{p['rss_slope_mb_per_1e5_steps']:+9.2f} {p['fds_min']:3d}-{p['fds_max']:<3d} "
                  f"{p['threads_min']:3d}-{p['threads_max']:<3d}  {verdict}")
            if p["rss_slope_pct_per_1e5_steps"] * 9 >= 10:
                print(f"{'':>8} at this slope, 9e5 steps after a fill (a 1e6 run with the default buffer) "
                      f"would grow the RSS by about {p['rss_slope_pct_per_1e5_steps'] * 9:.0f}%")
            for what in ("fds", "threads"):
                if p[f"{what}_changed_fill_to_end"]:
                    print(f"{'':>8} {what} changed from the fill sample to the end: {p[f'{what}_changed_fill_to_end']}")
    d = final_disk
    print(f"disk: recording parts {d['rrd'] / 2**20:.1f} MB, tlogs {d['tlog'] / 2**20:.1f} MB, run dir "
          f"{d['run_dir'] / 2**20:.1f} MB ({result['disk_bytes_per_step'] or 0:.0f} B/step; "
          f"{result.get('projected_disk_gib_for_target', 0):.2f} GiB for {args.steps} steps)")
    print(f"stopped: {how_stopped}; left running: {leftovers or 'nothing'}")
    print(f"targets (RSS growth < 10% after the fill, fds and threads constant): "
          f"{ {True: 'PASS', False: 'FAIL', None: 'n/a (run cut short or buffer never full)'}[result['passed']] }")

    # a run that did not reach --steps must not overwrite a finished result
    out = args.out if stop_reason == "steps reached" else args.out.with_suffix(".partial.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    if args.keep:
        print(f"kept {run_dir}")
    else:
        shutil.rmtree(run_dir, ignore_errors=True)
        up_out_path.unlink(missing_ok=True)
    if leftovers:
        return 1
    return 0 if stop_reason == "steps reached" else 1


if __name__ == "__main__":
    sys.exit(main())
