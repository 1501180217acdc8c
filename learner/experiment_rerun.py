"""The experiment's figures as a rerun recording (`<out>/experiment.rrd`), from the same run
files the PNGs are drawn from: open it with `rerun <out>/experiment.rrd`.

Entities, per task:
- `<task>/tracking_error/<agent>/seed<N>` and `.../mean`, `.../ci95_low`, `.../ci95_high`:
  mean |d| per episode (timeline `episode`);
- `<task>/cumulative_reward/<agent>/...`: the same for the episode's environment return
  (DQNE and DQNHE, as in the paper);
- `<task>/trajectories/<agent>/episode_<k>` (static): the first seed's track at the paper's
  episodes, over `<task>/trajectories/path`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from auv_sil.recording import recording_id_for, scene_xy
from learner.experiment import AGENTS, TRAJECTORY_EPISODES, Plan, config_file, curve_band, learning_curves, read_csv

SERIES = (("tracking_error", "mean_abs_d_m", AGENTS), ("cumulative_reward", "env_return", ("dqne", "dqnhe")))


def record_figures(plan: Plan) -> Path:
    """Write `<out>/experiment.rrd`; returns its path."""
    from auv_sil.config import load_config
    from autopilot_bridge.paths import make_path

    out = plan.out / "experiment.rrd"
    stream = rr.RecordingStream("auv-sil-experiment", recording_id=recording_id_for(plan.out.resolve()))
    stream.save(str(out))
    for task in sorted({j.task for j in plan.jobs if not j.label}):
        for name, column, agents in SERIES:
            for agent in agents:
                curves = learning_curves(plan, task, agent, column)
                if not curves:
                    continue
                entity = f"{task}/{name}/{agent}"
                for seed, values in curves.items():
                    send_series(stream, f"{entity}/seed{seed}", range(1, len(values) + 1), values)
                episodes, mean, half = curve_band(curves)
                send_series(stream, f"{entity}/mean", episodes, mean)
                send_series(stream, f"{entity}/ci95_low", episodes, np.subtract(mean, half))
                send_series(stream, f"{entity}/ci95_high", episodes, np.add(mean, half))
        first_seed = {}
        for job in plan.jobs:
            if job.task == task and not job.label:
                first_seed[job.agent] = min(first_seed.get(job.agent, job), job, key=lambda j: j.seed)
        for number, agent in enumerate(a for a in AGENTS if a in first_seed):
            run_dir = plan.out / "runs" / first_seed[agent].name
            if number == 0:  # the path the runs used (their config.yaml)
                run_config = run_dir / "config.yaml"
                path = make_path(load_config(run_config if run_config.exists() else config_file(task)).path)
                stream.log(f"{task}/trajectories/path",
                           rr.LineStrips2D([[scene_xy(n, e) for n, e in path.sample(400)]], colors=[(0, 0, 0)]),
                           static=True)
            for episode in TRAJECTORY_EPISODES[task]:
                track = read_csv(run_dir / "trajectories" / f"episode_{episode:04d}.csv")
                if track:
                    strip = [scene_xy(float(r["north"]), float(r["east"])) for r in track]
                    stream.log(f"{task}/trajectories/{agent}/episode_{episode}",
                               rr.LineStrips2D([strip], labels=[f"{agent.upper()} episode {episode}"]), static=True)
    stream.flush()
    stream.disconnect()
    return out


def send_series(stream: rr.RecordingStream, entity: str, episodes, values) -> None:
    stream.send_columns(entity, indexes=[rr.TimeColumn("episode", sequence=np.asarray(list(episodes), dtype=np.int64))],
                        columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))
