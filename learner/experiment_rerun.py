"""The experiment's figures as a rerun recording (`<out>/experiment.rrd`), from the same run
files the PNGs are drawn from: open it with `rerun <out>/experiment.rrd`.

Entities, per task:
- `<task>/tracking_error/<agent>/seed<N>` and `.../mean`, `.../ci95_low`, `.../ci95_high`:
  mean |d| per episode (timeline `episode`);
- `<task>/cumulative_reward/<agent>/...`: the same for the episode's environment return
  (DQNE and DQNHE, as in the paper);
- `<task>/trajectories/<agent>/episode_<k>` (static): the first seed's track at the paper's
  episodes, over `<task>/trajectories/path`.
The layout (`layout`): per task a row of the two curves (mean and 95 % band per agent; each seed
is in the entity tree) and the trajectories; timeline `episode`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from auv_sil.recording import recording_id_for, scene_xy
from learner.experiment import (AGENTS, Plan, curve_band, first_seed_jobs, learning_curves, run_path,
                               trajectories)

SERIES = (("tracking_error", "mean_abs_d_m", AGENTS), ("cumulative_reward", "env_return", ("dqne", "dqnhe")))


def layout(tasks: list[str]) -> rrb.Blueprint:
    """Per task, a row: tracking error and cumulative reward per episode (every agent's mean and
    95 % band; the seeds are in the entity tree, hidden), and the trajectories over the path."""
    def curves(task: str, name: str, title: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=f"{task}: {title}", origin=f"/{task}/{name}",
                                  contents=["$origin/*/mean", "$origin/*/ci95_low", "$origin/*/ci95_high"],
                                  plot_legend=rrb.PlotLegend(rrb.components.Corner2D.RightTop))

    rows = [rrb.Horizontal(curves(task, "tracking_error", "mean |d| per episode (m)"),
                           curves(task, "cumulative_reward", "return per episode"),
                           rrb.Spatial2DView(name=f"{task}: trajectories (north up, m)", origin=f"/{task}/trajectories"))
            for task in tasks]
    return rrb.Blueprint(rrb.Vertical(*rows), rrb.TimePanel(timeline="episode", state="collapsed"),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))


def record_figures(plan: Plan) -> Path:
    """Write `<out>/experiment.rrd` (with its layout); returns its path."""
    out = plan.out / "experiment.rrd"
    tasks = sorted({j.task for j in plan.jobs if not j.label})
    stream = rr.RecordingStream("auv-sil-experiment", recording_id=recording_id_for(plan.out.resolve()))
    stream.save(str(out), default_blueprint=layout(tasks))
    for task in tasks:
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
        for number, (agent, job) in enumerate(first_seed_jobs(plan, task).items()):
            if number == 0:  # the path the runs used
                stream.log(f"{task}/trajectories/path",
                           rr.LineStrips2D([[scene_xy(n, e) for n, e in run_path(plan, job).sample(400)]],
                                           colors=[(0, 0, 0)]), static=True)
            for episode, track in trajectories(plan, job).items():
                strip = [scene_xy(float(r["north"]), float(r["east"])) for r in track]
                stream.log(f"{task}/trajectories/{agent}/episode_{episode}",
                           rr.LineStrips2D([strip], labels=[f"{agent.upper()} episode {episode}"]), static=True)
    stream.flush()
    stream.disconnect()
    return out


def send_series(stream: rr.RecordingStream, entity: str, episodes, values) -> None:
    stream.send_columns(entity, indexes=[rr.TimeColumn("episode", sequence=np.asarray(list(episodes), dtype=np.int64))],
                        columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))
