"""`auv-sil experiment`: the paper's experiments — tasks x agents x seeds — through the real
three-process stack in lockstep, in parallel, resumable, with statistics and figures.

Each job is one `auv-sil up` (simulator + learner + simulated trainer, or no trainer for DQNE) in
its own run directory `<out>/runs/<task>__<agent>__seed<N>`; a finished job has `done.json` and is
not redone; an interrupted one resumes from its checkpoint. The LOS+PID baseline runs once per
task (`auv-sil follow`).

Episodes to converge (one definition, used everywhere): the learner runs a greedy evaluation from
fixed start poses every `eval_every` episodes (eval.csv). With E_k the evaluation's mean |d| after
episode k and F the mean of the last two evaluations, the run has converged at the first k such
that E_j <= max(1.2 F, F + 1 m) for every evaluation j >= k. A run whose final level F is above
CONVERGED_MAX_ERROR_M (5 m: far worse than the LOS+PID baseline's ~1.3 m) has not converged.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import statistics
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any, Callable

from autopilot_bridge.episodes import LOST_MEAN_ABS_D_M, becomes_policy, lost_start

log = logging.getLogger("learner.experiment")

REPO_CONFIGS = Path(__file__).resolve().parents[1] / "configs"
PAPER_EPISODES = {"line": 50, "sinusoid": 100}
TRAJECTORY_EPISODES = {"line": (1, 5, 10, 15, 50), "sinusoid": (1, 10, 20, 25, 60, 100)}
AGENTS = ("dqne", "dqnh", "dqnhe")


@dataclass(frozen=True)
class Job:
    task: str
    agent: str
    seed: int
    episodes: int
    overrides: tuple[str, ...] = ()
    label: str = ""

    @property
    def name(self) -> str:
        return f"{self.task}__{self.agent}__seed{self.seed}" + (f"__{self.label}" if self.label else "")


@dataclass
class Plan:
    out: Path
    jobs: list[Job]
    eval_every: int
    baseline_episodes: int
    overrides: tuple[str, ...] = ()
    """`--set` overrides of the whole sweep: every job's and the baseline's (in job.overrides too)."""


def config_file(task: str) -> Path:
    return REPO_CONFIGS / f"{task}.yaml"


def job_command(job: Job, run_dir: Path, eval_every: int, resume: bool) -> list[str]:
    trainer = "none" if job.agent == "dqne" else "simulated"
    sets = [f"agent.seed={job.seed}", f"episode.seed={job.seed}", f"episode.eval_every={eval_every}",
            "episode.checkpoint_every=5", "recording.enabled=false",  # ~60 MB of .rrd per run otherwise
            f"episode.record_trajectories=[{','.join(str(e) for e in TRAJECTORY_EPISODES.get(job.task, ()))}]",
            *job.overrides]
    from auv_sil.processes import free_udp_port  # unique within this sweep: jobs run concurrently

    cmd = [sys.executable, "-m", "auv_sil", "up", "--config", str(config_file(job.task)),
           "--ports", f"{free_udp_port()},{free_udp_port()}",
           "--agent", job.agent, "--trainer", trainer, "--episodes", str(job.episodes), "--lockstep",
           "--run-dir", str(run_dir), "--gcs-port", "14550"]
    if resume:
        cmd.append("--resume")
    for s in sets:
        cmd += ["--set", s]
    return cmd


def run_job(job: Job, out: Path, eval_every: int) -> dict[str, Any]:
    """Run (or resume, or skip) one job; returns its done.json content."""
    run_dir = out / "runs" / job.name
    done = run_dir / "done.json"
    if done.exists():
        return json.loads(done.read_text())
    resume = (run_dir / "checkpoint.pt").exists()
    started = time.monotonic()
    from auv_sil.processes import child_env  # the run's `up` dies with this sweep (SIGTERM: it checkpoints)

    proc = subprocess.run(job_command(job, run_dir, eval_every, resume), capture_output=True, text=True,
                          env=child_env())
    if proc.returncode != 0:
        raise RuntimeError(f"{job.name}: auv-sil up exited {proc.returncode}:\n{proc.stderr[-2000:]}")
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    if summary.get("interrupted"):  # stopped from outside: not done, the next sweep resumes it
        raise RuntimeError(f"{job.name}: interrupted after {summary.get('episodes_done', '?')} episodes; "
                           f"run the sweep again to resume it")
    result = {"job": asdict(job), "wall_s": round(time.monotonic() - started, 1), "summary": summary}
    done.write_text(json.dumps(result))
    return result


def with_overrides(plan: Plan, overrides: list[str] | tuple[str, ...]) -> Plan:
    """The plan with these config overrides added to every job and the baseline, each checked
    against the config loader first (a wrong key fails here, not in 30 runs later)."""
    from auv_sil.config import ConfigError, load_config

    jobs = [replace(j, overrides=(*j.overrides, *overrides)) for j in plan.jobs]
    for task, job_overrides in sorted({(j.task, j.overrides) for j in jobs}):
        try:
            load_config(config_file(task), list(job_overrides))
        except ConfigError as err:
            raise ValueError(f"--set: {err}") from None
    return replace(plan, jobs=jobs, overrides=(*plan.overrides, *overrides))


def run_baseline(task: str, out: Path, episodes: int, overrides: tuple[str, ...] = (),
                 eval_starts: bool = False) -> dict[str, Any]:
    """LOS+PID through the bridge on the same task (and overrides): from `episodes` random starts
    of the training distribution, or with `eval_starts` from the greedy evaluations' own starts
    and noise seeds (`episodes` of them), the apples-to-apples reference for the final figures."""
    path = out / "baseline" / (f"{task}_eval_starts.json" if eval_starts else f"{task}.json")
    if path.exists():
        return json.loads(path.read_text())
    path.parent.mkdir(parents=True, exist_ok=True)
    from auv_sil.processes import child_env, free_udp_port

    port = free_udp_port()
    sets = [arg for o in overrides for arg in ("--set", o)]
    sim = subprocess.Popen([sys.executable, "-m", "auv_sil", "sim", "--config", str(config_file(task)),
                            "--lockstep", "--out", f"udpout:127.0.0.1:{port}", "--tlog", "", *sets],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=child_env())
    try:
        proc = subprocess.run([sys.executable, "-m", "auv_sil", "follow", "--config", str(config_file(task)),
                               "--master", f"udpin:127.0.0.1:{port}", "--episodes", str(episodes), *sets,
                               *(["--eval-starts"] if eval_starts else [])],
                              capture_output=True, text=True, timeout=3600, env=child_env())
    finally:
        sim.send_signal(2)
        sim.wait(30)
    if proc.returncode != 0:
        raise RuntimeError(f"baseline {task}: follow exited {proc.returncode}:\n{proc.stderr[-2000:]}")
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    path.write_text(json.dumps(summary))
    return summary


def sweep(plan: Plan, workers: int, backend: str = "local", address: str | None = None,
          progress_every_s: float = 30.0, alongside: list[Callable[[], Any]] = ()) -> list[dict[str, Any]]:
    """Run every job, `workers` at a time, with a progress line per finished job and, every
    `progress_every_s`, one over the whole sweep (episodes done, rate, ETA). `alongside`: calls
    (the baselines) run locally in the same pool, first; their results are not returned."""
    plan.out.mkdir(parents=True, exist_ok=True)
    stop = threading.Event()
    monitor = threading.Thread(target=_report_progress, args=(plan, progress_every_s, stop), daemon=True)
    monitor.start()
    try:
        if backend == "ray":
            return _sweep_ray(plan, address)
        return _sweep_local(plan, workers, alongside)
    finally:
        stop.set()
        monitor.join()


def _sweep_local(plan: Plan, workers: int, alongside: list[Callable[[], Any]] = ()) -> list[dict[str, Any]]:
    results: list[dict[str, Any]] = []
    started = time.monotonic()
    with ThreadPoolExecutor(max_workers=workers) as pool:
        side = [pool.submit(call) for call in alongside]  # short: a worker then takes a job
        futures = {pool.submit(run_job, job, plan.out, plan.eval_every): job for job in plan.jobs}
        for n, future in enumerate(as_completed(futures), start=1):
            job = futures[future]
            result = future.result()
            results.append(result)
            print(f"[{n}/{len(plan.jobs)}] {job.name} done ({result['wall_s']:.0f} s); "
                  f"elapsed {(time.monotonic() - started) / 60:.1f} min", file=sys.stderr, flush=True)
        for future in side:
            future.result()
    return results


def episodes_done(plan: Plan) -> int:
    """Training episodes finished so far over all jobs (rows of their metrics.csv)."""
    done = 0
    for job in plan.jobs:
        try:
            with open(plan.out / "runs" / job.name / "metrics.csv") as f:
                done += max(sum(1 for _ in f) - 1, 0)
        except FileNotFoundError:
            pass
    return done


def sweep_steps(plan: Plan) -> dict[str, int]:
    """Lockstep steps the sweep's runs took: training (metrics.csv), greedy evaluation and policy
    selection (eval.csv)."""
    steps = {"training": 0, "evaluation": 0, "selection": 0}
    for job in plan.jobs:
        run_dir = plan.out / "runs" / job.name
        steps["training"] += sum(int(r["steps"]) for r in read_csv(run_dir / "metrics.csv"))
        for row in read_csv(run_dir / "eval.csv"):
            steps["evaluation"] += int(row.get("eval_steps") or 0)
            steps["selection"] += int(row.get("selection_steps") or 0)
    return steps


def _report_progress(plan: Plan, every_s: float, stop: threading.Event) -> None:
    total = sum(job.episodes for job in plan.jobs)
    started, at_start = time.monotonic(), episodes_done(plan)
    while not stop.wait(every_s):
        done = episodes_done(plan)
        elapsed = time.monotonic() - started
        rate = (done - at_start) / elapsed  # episodes per second, this session's
        eta = f"eta {(total - done) / rate / 60:.1f} min" if rate > 0 else "eta unknown"
        print(f"sweep: {done}/{total} episodes ({100 * done / total:.0f}%), {elapsed / 60:.1f} min, "
              f"{rate * 60:.1f} episodes/min, {eta}", file=sys.stderr, flush=True)


def _sweep_ray(plan: Plan, address: str | None) -> list[dict[str, Any]]:
    try:
        import ray
    except ImportError:
        raise RuntimeError("--backend ray needs the 'ray' extra: pip install -e '.[ray]'") from None
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(run_job)
    refs = [remote.remote(job, plan.out, plan.eval_every) for job in plan.jobs]
    return ray.get(refs)


# ----------------------------------------------------------------- analysis
def read_csv(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


CONVERGED_MAX_ERROR_M = LOST_MEAN_ABS_D_M


def episodes_to_converge(evals: list[tuple[int, float]]) -> int | None:
    """The module docstring's definition; None if the run never converged."""
    if len(evals) < 2:
        return None
    final = (evals[-1][1] + evals[-2][1]) / 2
    if final > CONVERGED_MAX_ERROR_M:
        return None
    bound = max(1.2 * final, final + 1.0)
    converged = None
    for episode, error in reversed(evals):
        if error > bound:
            break
        converged = episode
    return converged


def mean_ci(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95% confidence interval (t distribution)."""
    values = [v for v in values if v is not None and not math.isnan(v)]
    if not values:
        return math.nan, math.nan
    if len(values) == 1:
        return values[0], math.nan
    from scipy import stats

    sem = statistics.stdev(values) / math.sqrt(len(values))
    return statistics.fmean(values), sem * float(stats.t.ppf(0.975, len(values) - 1))


def job_evaluations(plan: Plan, job: Job) -> tuple[list[tuple[int, float]], list[float]]:
    """A run's greedy evaluations: (episode, mean |d|) each, and the RMS cross-track errors."""
    rows = read_csv(plan.out / "runs" / job.name / "eval.csv")
    return ([(int(r["episode"]), float(r["eval_mean_abs_d_m"])) for r in rows],
            [float(r["eval_rms_cross_track_m"]) for r in rows if r["eval_rms_cross_track_m"] != ""])


NEWEST_KEYS = ("mean_abs_d_m", "rms_cross_track_m", "terminations")
EVAL_KEYS = tuple(f"eval_{k}" for k in NEWEST_KEYS) + ("policy_episode",)
"""What a policy's evaluation row says of it (kept_by)."""


def without_selection(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    """eval.csv rows as the run would have written them without policy selection: the newest
    network's evaluation wherever the policy was an older one. Exact: selection does not change
    the training (tests/test_up.py checks it with the simulated trainer)."""
    return [{**r, **{f"eval_{k}": r[f"newest_{k}"] for k in NEWEST_KEYS}}
            if r.get("newest_terminations") else r for r in rows]


def kept_by(rows: list[dict[str, str]], keep: str) -> list[dict[str, str]]:
    """eval.csv rows of a run with policy selection as it would have written them keeping its
    policy by another rule (agent.policy_selection_keep: newest or best), from the newest network's
    columns of each row: its selection |d| and terminations, and its evaluation. Exact: the rule
    leaves training unchanged, and a kept network flies the fixed evaluation starts as it did
    when it was the newest. A row whose policy flew a greedy rule its learner chose after the last
    episode (agent.greedy_rule_candidates: eval_greedy_rule differs from the first row's) keeps
    its recorded evaluation where the rule keeps the network it recorded (those flights exist
    only for that network)."""
    kept: tuple[dict[str, str], float] | None = None
    judged = []
    base_rule = rows[0].get("eval_greedy_rule", "") if rows else ""
    for recorded, row in zip(rows, without_selection(rows)):
        selection_d = float(row["selection_mean_abs_d_m"])
        if becomes_policy(row["selection_terminations"], selection_d, kept[1] if kept else None, keep):
            kept = ({**row, "policy_episode": row["episode"]}, selection_d)
        policy = kept[0] if kept else {**row, "policy_episode": row["episode"]}  # none kept: the newest
        if recorded.get("eval_greedy_rule", "") != base_rule and policy["policy_episode"] == recorded["policy_episode"]:
            policy = recorded
        older = policy["policy_episode"] != row["episode"]  # then the run also records the newest's evaluation
        newest = {f"newest_{k}": row[f"eval_{k}"] if older else "" for k in NEWEST_KEYS}
        judged.append({**row, **{k: policy[k] for k in EVAL_KEYS}, **newest})
    return judged


def run_figures(rows: list[dict[str, str]]) -> dict[str, Any]:
    """One run's figures from its eval.csv rows: episodes to converge, final level (mean |d| and
    RMS over the last two evaluations; RMS None without ground truth) and whether one of the last
    three evaluations lost a start."""
    evals = [(int(r["episode"]), float(r["eval_mean_abs_d_m"])) for r in rows]
    rms = [float(r["eval_rms_cross_track_m"]) for r in rows if r["eval_rms_cross_track_m"] != ""]
    travel = [float(r["eval_rudder_travel_deg_s"]) for r in rows if r.get("eval_rudder_travel_deg_s", "") != ""]
    return {"converged": episodes_to_converge(evals),
            "final_d": statistics.fmean(e for _, e in evals[-2:]) if evals else None,
            "final_rms": statistics.fmean(rms[-2:]) if rms else None,
            "final_travel": statistics.fmean(travel[-2:]) if travel else None,
            "lost_last3": any(lost_start(r["eval_terminations"], float(r["eval_mean_abs_d_m"])) for r in rows[-3:])}


def summarize(plan: Plan, baselines: dict[str, dict[str, Any]],
              same_start_baselines: dict[str, dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """One row per (task, agent, variant) over its seeds, then the LOS+PID rows. rms_vs_los_pid is
    the final greedy RMS over LOS+PID's RMS from the same evaluation starts (where measured)."""
    same_start_baselines = same_start_baselines or {}
    rows = []
    groups: dict[tuple[str, str, str], list[Job]] = {}
    for job in plan.jobs:
        groups.setdefault((job.task, job.agent, job.label), []).append(job)
    for (task, agent, label), jobs in groups.items():
        figures = [run_figures(read_csv(plan.out / "runs" / job.name / "eval.csv")) for job in jobs]
        reached = [f["converged"] for f in figures if f["converged"] is not None]
        with_truth = [f for f in figures if f["final_rms"] is not None]  # a real vehicle's runs have no RMS
        final_d = [f["final_d"] for f in with_truth]
        rms_mean, rms_ci = mean_ci([f["final_rms"] for f in with_truth])
        reference = same_start_baselines.get(task, {}).get("rms_cross_track_m")
        travel = [f["final_travel"] for f in figures if f["final_travel"] is not None]
        travel_mean = statistics.fmean(travel) if travel else None
        travel_reference = same_start_baselines.get(task, {}).get("rudder_travel_deg_s")
        rows.append({
            "task": task, "agent": agent, "variant": label, "seeds": len(jobs),
            "converged_runs": len(reached),
            "episodes_to_converge_median": statistics.median(reached) if reached else None,
            "episodes_to_converge_min": min(reached) if reached else None,
            "episodes_to_converge_max": max(reached) if reached else None,
            "final_greedy_mean_abs_d_m": round(statistics.fmean(final_d), 3) if final_d else None,
            "final_greedy_rms_xte_m": round(rms_mean, 3) if not math.isnan(rms_mean) else None,
            "final_greedy_rms_xte_ci95_m": round(rms_ci, 3) if not math.isnan(rms_ci) else None,
            "rms_vs_los_pid": round(rms_mean / reference, 3) if reference and not math.isnan(rms_mean) else None,
            "seeds_lost_start_last3": sum(f["lost_last3"] for f in figures),
            "final_rudder_travel_deg_s": round(travel_mean, 3) if travel_mean is not None else None,
            "rudder_travel_vs_los_pid": round(travel_mean / travel_reference, 2)
            if travel_mean is not None and travel_reference else None,
        })
    for label, by_task, ratio in (("los-pid (baseline)", baselines, None),
                                  ("los-pid (evaluation starts)", same_start_baselines, 1.0)):
        for task, base in by_task.items():
            rows.append({"task": task, "agent": label, "variant": "", "seeds": base["episodes"],
                         "converged_runs": None, "episodes_to_converge_median": None,
                         "episodes_to_converge_min": None, "episodes_to_converge_max": None,
                         "final_greedy_mean_abs_d_m": base["mean_abs_d_m"],
                         "final_greedy_rms_xte_m": base["rms_cross_track_m"], "final_greedy_rms_xte_ci95_m": None,
                         "rms_vs_los_pid": ratio, "seeds_lost_start_last3": None,
                         "final_rudder_travel_deg_s": base.get("rudder_travel_deg_s"),
                         "rudder_travel_vs_los_pid": ratio})
    return rows


def write_table(rows: list[dict[str, Any]], out: Path) -> None:
    with open(out / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (out / "summary.json").write_text(json.dumps(rows, indent=1))
    lines = ["| task | agent | variant | seeds | converged | episodes to converge, median [min-max] | "
             "final greedy mean abs d (m) | final greedy RMS xte (m) | RMS / LOS+PID's (same starts) | "
             "seeds with a lost start in the last 3 evaluations | rudder travel (deg/s) | travel / LOS+PID's |",
             "|" + "---|" * 12]
    for r in rows:
        conv = ("" if r["episodes_to_converge_median"] is None else
                f"{r['episodes_to_converge_median']:g} [{r['episodes_to_converge_min']}-{r['episodes_to_converge_max']}]")
        ci = f" +- {r['final_greedy_rms_xte_ci95_m']}" if r["final_greedy_rms_xte_ci95_m"] is not None else ""
        lines.append(f"| {r['task']} | {r['agent']} | {r['variant']} | {r['seeds']} | "
                     f"{'' if r['converged_runs'] is None else r['converged_runs']} | {conv} | "
                     f"{r['final_greedy_mean_abs_d_m']} | {r['final_greedy_rms_xte_m']}{ci} | "
                     f"{'' if r['rms_vs_los_pid'] is None else r['rms_vs_los_pid']} | "
                     f"{'' if r['seeds_lost_start_last3'] is None else r['seeds_lost_start_last3']} | "
                     f"{'' if r.get('final_rudder_travel_deg_s') is None else r['final_rudder_travel_deg_s']} | "
                     f"{'' if r.get('rudder_travel_vs_los_pid') is None else r['rudder_travel_vs_los_pid']} |")
    (out / "summary.md").write_text("\n".join(lines) + "\n")


def learning_curves(plan: Plan, task: str, agent: str, column: str) -> dict[int, list[float]]:
    """seed -> the per-episode values of a metrics.csv column, for the paper jobs (no label)."""
    curves = {}
    for job in plan.jobs:
        if job.task == task and job.agent == agent and not job.label:
            values = [float(r[column]) for r in read_csv(plan.out / "runs" / job.name / "metrics.csv")]
            if values:
                curves[job.seed] = values
    return curves


def curve_band(curves: dict[int, list[float]]) -> tuple[list[int], list[float], list[float]]:
    """Episodes 1..n (n: the shortest curve), the mean over seeds and its 95% CI half-width (0
    where one seed gives none)."""
    n = min(len(c) for c in curves.values())
    stats_ = [mean_ci([c[i] for c in curves.values()]) for i in range(n)]
    return (list(range(1, n + 1)), [s[0] for s in stats_],
            [0.0 if math.isnan(s[1]) else s[1] for s in stats_])


def first_seed_jobs(plan: Plan, task: str) -> dict[str, Job]:
    """agent -> its lowest-seed paper job (no label) on `task`, in AGENTS order: the run whose
    trajectories the figures show."""
    jobs = [j for j in plan.jobs if j.task == task and not j.label]
    return {agent: min((j for j in jobs if j.agent == agent), key=lambda j: j.seed)
            for agent in AGENTS if any(j.agent == agent for j in jobs)}


def run_path(plan: Plan, job: Job) -> Any:
    """The target path the run used (its config.yaml; the task's config before it ran)."""
    from auv_sil.config import load_config
    from autopilot_bridge.paths import make_path

    run_config = plan.out / "runs" / job.name / "config.yaml"
    return make_path(load_config(run_config if run_config.exists() else config_file(job.task)).path)


def trajectories(plan: Plan, job: Job) -> dict[int, list[dict[str, str]]]:
    """episode -> the run's recorded track (trajectories/*.csv rows), for the paper's episodes
    that it recorded."""
    tracks = {episode: read_csv(plan.out / "runs" / job.name / "trajectories" / f"episode_{episode:04d}.csv")
              for episode in TRAJECTORY_EPISODES.get(job.task, ())}
    return {episode: track for episode, track in tracks.items() if track}


def plot(plan: Plan) -> list[Path]:
    """The paper's figures: trajectories, tracking error and cumulative reward with 95% CI."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = []
    tasks = sorted({j.task for j in plan.jobs})
    for task in tasks:
        shown = first_seed_jobs(plan, task)
        agents = list(shown)
        # trajectories of the first seed at the paper's episodes, over the path that run used
        fig, axes = plt.subplots(1, len(agents), figsize=(5 * len(agents), 4.5), squeeze=False)
        for ax, agent in zip(axes[0], agents):
            job = shown[agent]
            pts = run_path(plan, job).sample(400)
            ax.plot([p[1] for p in pts], [p[0] for p in pts], "k--", lw=1.5, label="target")
            for episode, track in trajectories(plan, job).items():
                ax.plot([float(r["east"]) for r in track], [float(r["north"]) for r in track],
                        lw=1, label=f"episode {episode}")
            ax.set_title(f"{agent.upper()} ({task}, seed {job.seed})")
            ax.set_xlabel("east (m)")
            ax.set_ylabel("north (m)")
            ax.set_aspect("equal", adjustable="datalim")
            ax.legend(fontsize=7)
        figures.append(_save(fig, plan.out / f"trajectories_{task}.png"))
        for column, ylabel, name, subset in (
                ("mean_abs_d_m", "tracking error: mean |d| (m)", "tracking_error", agents),
                ("env_return", "cumulative environment reward", "cumulative_reward",
                 [a for a in agents if a in ("dqne", "dqnhe")])):
            fig, ax = plt.subplots(figsize=(7, 4.5))
            for agent in subset:
                curves = learning_curves(plan, task, agent, column)
                if not curves:
                    continue
                episodes, mean, half = curve_band(curves)
                ax.plot(episodes, mean, label=f"{agent.upper()} (n={len(curves)})")
                ax.fill_between(episodes, [m - h for m, h in zip(mean, half)],
                                [m + h for m, h in zip(mean, half)], alpha=0.2)
            ax.set_xlabel("episode")
            ax.set_ylabel(ylabel)
            ax.set_title(f"{task}: mean and 95% CI over seeds")
            ax.legend()
            figures.append(_save(fig, plan.out / f"{name}_{task}.png"))
    return figures


def plot_ablation(plan: Plan, name: str) -> Path:
    """Episodes to converge and final greedy mean |d| per level of the plan's ablation `name`,
    one dot a seed (runs that did not converge are drawn at the episode budget with an x)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ablation_jobs = [j for j in plan.jobs if ablation_of(j) == name]
    labels = list(dict.fromkeys(j.label for j in ablation_jobs))
    fig, (ax_conv, ax_err) = plt.subplots(1, 2, figsize=(10, 4))
    for x, label in enumerate(labels):
        jobs = [j for j in ablation_jobs if j.label == label]
        for k, job in enumerate(jobs):
            at = x + 0.08 * (k - (len(jobs) - 1) / 2)  # seeds side by side, not on top of each other
            evals, _ = job_evaluations(plan, job)
            converged = episodes_to_converge(evals)
            ax_conv.plot(at, job.episodes if converged is None else converged, "x" if converged is None else "o",
                         color="tab:red" if converged is None else "tab:blue")
            if len(evals) >= 2:
                ax_err.plot(at, statistics.fmean(e for _, e in evals[-2:]), "o", color="tab:blue")
    for ax, ylabel in ((ax_conv, "episodes to converge (x: not converged)"),
                       (ax_err, "final greedy mean |d| (m)")):
        ax.set_xticks(range(len(labels)), [label.split("=", 1)[1] for label in labels])
        ax.set_xlabel(ABLATIONS[name][0] if name in ABLATIONS else name)
        ax.set_ylabel(ylabel)
    fig.suptitle(f"ablation: {name} ({ablation_jobs[0].task}, {ablation_jobs[0].agent.upper()}, "
                 f"{len(ablation_jobs) // len(labels)} seeds)")
    return _save(fig, plan.out / f"ablation_{name.replace('.', '_')}.png")


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


# ----------------------------------------------------------------- presets
def paper_plan(out: Path, tasks: list[str], agents: list[str], seeds: int, episodes: dict[str, int],
               eval_every: int, first_seed: int = 0) -> Plan:
    """tasks x agents x seeds first_seed .. first_seed + seeds - 1."""
    jobs = [Job(task, agent, seed, episodes[task]) for task in tasks for agent in agents
            for seed in range(first_seed, first_seed + seeds)]
    return Plan(out, jobs, eval_every, baseline_episodes=5)


ABLATIONS: dict[str, tuple[str, list[Any]]] = {
    "feedback": ("trainer.feedback_probability", [0.1, 0.3, 1.0]),
    "error": ("trainer.error_rate", [0.0, 0.1, 0.3]),
    "delay": ("trainer.delay_fixed_s", [0.2, 1.0, 4.0]),  # with the default step credit
    "current": ("current.speed", [0.0, 0.2, 0.5]),
}


def ablation_plan(out: Path, name: str, seeds: int, episodes: int, eval_every: int, first_seed: int = 0) -> Plan:
    """DQNHE on the line at each level of one ablation, or of every one (name "all": one table,
    a figure per ablation)."""
    names = sorted(ABLATIONS) if name == "all" else [name]
    jobs = [Job("line", "dqnhe", seed, episodes, (f"{ABLATIONS[n][0]}={v}",), f"{n}={v}")
            for n in names for v in ABLATIONS[n][1] for seed in range(first_seed, first_seed + seeds)]
    return Plan(out, jobs, eval_every, baseline_episodes=0)


def ablation_of(job: Job) -> str:
    """The ablation a labelled job belongs to (its label is "<ablation>=<level>")."""
    return job.label.split("=")[0]


def ablation_names(plan: Plan) -> list[str]:
    """The ablations a labelled plan holds, in order."""
    return list(dict.fromkeys(ablation_of(j) for j in plan.jobs))


def evaluation_starts(task: str, overrides: tuple[str, ...]) -> int:
    """How many starts a greedy evaluation of this task flies (episode.eval_starts)."""
    from auv_sil.config import load_config

    return load_config(config_file(task), list(overrides)).episode.eval_starts


def run_experiment(plan: Plan, workers: int, backend: str, address: str | None,
                   progress_every_s: float = 30.0, recording: Callable[[Plan], Path] | None = None) -> dict[str, Any]:
    """Run the plan's jobs and baselines, write the table and figures; `recording(plan)` writes
    the sweep's rerun recording (learner/experiment_rerun.py: record_figures), when given."""
    started, cpu_at_start = time.monotonic(), os.times()
    tasks = sorted({j.task for j in plan.jobs}) if plan.baseline_episodes else []
    # the baselines (a simulator and LOS+PID each) run in the sweep's pool beside the runs: they
    # write their files in plan.out/baseline, which the calls below then read
    alongside = [call for task in tasks for call in (
        partial(run_baseline, task, plan.out, plan.baseline_episodes, plan.overrides),
        partial(run_baseline, task, plan.out, evaluation_starts(task, plan.overrides), plan.overrides,
                eval_starts=True))]
    results = sweep(plan, workers, backend, address, progress_every_s, alongside)
    baselines, same_start = {}, {}
    if plan.baseline_episodes:
        for task in tasks:
            baselines[task] = run_baseline(task, plan.out, plan.baseline_episodes, plan.overrides)
            same_start[task] = run_baseline(task, plan.out, evaluation_starts(task, plan.overrides),
                                            plan.overrides, eval_starts=True)
    rows = summarize(plan, baselines, same_start)
    write_table(rows, plan.out)
    if not any(j.label for j in plan.jobs):
        figures = plot(plan) + ([recording(plan)] if recording is not None else [])
    else:
        figures = [plot_ablation(plan, name) for name in ablation_names(plan)]
    cpu_now = os.times()  # local runs are waited-for children: their CPU adds up here (Ray's do not)
    children_cpu_s = (cpu_now.children_user + cpu_now.children_system
                      - cpu_at_start.children_user - cpu_at_start.children_system)
    return {"command": "experiment", "out": str(plan.out), "jobs": len(results),
            "steps": sweep_steps(plan), "cpu_s": round(children_cpu_s, 1) if backend == "local" else None,
            "workers": workers, "backend": backend, "overrides": list(plan.overrides), "wall_time_s": round(time.monotonic() - started, 1),
            "summary": str(plan.out / "summary.md"), "figures": [str(f) for f in figures],
            "table": rows, "cpu_count": os.cpu_count()}
