"""Regenerate docs/results/ from finished `auv-sil experiment` sweeps: the two agent presets on
both tasks (three agents, seeds 0-9) and the tuning ablation (DQNE, seeds 100-...).

    python docs/make_results.py --improved SWEEP --paper SWEEP [--tuning DIR] [--compare RESULTS]
                                [--probe LABEL=SWEEP[,SWEEP...] ...] [--keep LABEL=SOURCE[,SOURCE...] ...]
    python docs/make_results.py --probe LABEL=SWEEP[,SWEEP...] ...   (the probe table alone)

SWEEP is an experiment's --out (its runs/, baseline/ and summary.json: run `auv-sil experiment`
on it once more after it finished to add anything missing, such as LOS+PID from the evaluation
starts). --improved and --paper also take several sources, merged run by run (a later one's run
over an earlier's), and a source may be a results folder such as docs/results/paper, the runs it
holds: cells whose code did not change are not run again to be tabled (`--improved
docs/results/improved,SWEEP` with SWEEP the cells run again; `--paper docs/results/paper`).
DIR holds one experiment --out per ablation variant (names in VARIANTS, and sel4: DQNE with
agent.policy_selection_starts=4). The improved preset selects its policy (4 starts); its runs
also give the preset without selection (`without_selection`: the newest network's evaluations,
which every run records; selection leaves training unchanged), reported as rows of their own.
--compare is the docs/results/improved/ folder of an earlier improved sweep run without selection
(e.g. from `git worktree add` of an earlier commit): how many of its runs the selection runs,
judged without selection, repeat value for value is printed, per agent. Without --tuning the
tuning and selection tables (DQNE on the tuning seeds) are left as they are. Each --probe is one
setting tried on the tuning seeds (the sweeps that ran it, e.g. one per agent): probes.md and
the <!-- probes --> table compare them cell by cell (without --probe: left as they are). Writes, under
docs/results/: <preset>/<task>/ (summary, each run's eval.csv, the experiment's figures),
presets.md (the headline table against the issue's targets and the presets side by side),
tuning.md (the ablation), selection.md (policy selection on the tuning seeds, the same runs with
and without it), keep.md (each --keep LABEL=SOURCE's runs judged by both keep rules of policy
selection, agent.policy_selection_keep), greedy_evaluations.png (median greedy evaluation per episode, each preset),
and the same tables between the <!-- bar -->, <!-- side-by-side -->, <!-- tuning -->,
<!-- selection --> markers of docs/results/README.md and README.md. Everything here is read from the runs' own
files; nothing is typed in.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from autopilot_bridge.episodes import lost_start  # noqa: E402
from learner.experiment import AGENTS, read_csv  # noqa: E402
from learner.experiment import run_figures as experiment_run_figures  # noqa: E402
from learner.experiment import kept_by, without_selection  # noqa: E402

RESULTS = REPO / "docs" / "results"
NO_SELECTION = "improved without selection"  # the improved runs judged by their newest networks
COLOURS = {"improved": "C0", "paper": "C1", NO_SELECTION: "C2"}  # the same in every panel
TASKS = ("line", "sinusoid")

# the bar for the improved preset: converged runs (of 10), median episodes, RMS / LOS+PID's
TARGETS = {("line", "dqne"): (10, 10, 1.0), ("line", "dqnh"): (10, 5, 1.1), ("line", "dqnhe"): (10, 5, 1.1),
           ("sinusoid", "dqne"): (10, 20, 1.0), ("sinusoid", "dqnhe"): (10, 10, 1.0),
           ("sinusoid", "dqnh"): (9, 20, 1.2)}

# issue 30's goal: the kept policies' rudder travel over LOS+PID's from the same starts
CALM_GOAL = {"dqne": 1.5, "dqnhe": 1.5, "dqnh": 2.0}

# ablation variants: directory under --tuning -> (task, what differs from the preset shipped before)
VARIANTS = {
    "abl_paper": ("line", "paper preset (MSE, no double DQN, no clipping; paper state)"),
    "abl_v1": ("line", "as shipped before: Huber + double DQN + clipping, paper state, hard target copy / 200"),
    "abl_ext": ("line", "+ extended state (yaw rate, rudder) alone"),
    "abl_norm": ("line", "+ state normalisation alone"),
    "abl_polyak": ("line", "+ Polyak target (tau 0.01 every update) alone"),
    "t_line": ("line", "all three: the improved preset now"),
    "abl_sin_v1": ("sinusoid", "as shipped before"),
    "abl_sin_v2": ("sinusoid", "all three: the improved preset now"),
}
OLDER_PROBE = {"t_line"}  # ran before policy_change probed the last 10,000 states: not comparable
TUNING_EPISODES = {"line": 15, "sinusoid": 30}  # a longer run's first 15 episodes are a 15-episode run (lockstep)
TUNING_SEEDS = range(100, 105)  # every variant ran these (the improved preset on the line also 105-109)


@dataclass(frozen=True)
class Run:
    name: str  # task__agent__seedN, as experiment names its run directories
    eval_csv: Path


def is_results_folder(out: Path) -> bool:
    """A docs/results/<preset>/ folder (what this script wrote from a sweep), not a sweep."""
    return not (out / "runs").exists() and any((out / task / "eval").is_dir() for task in TASKS)


def runs_of(*outs: Path) -> list[Run]:
    """The finished runs of sweeps (runs/* with a done.json) or results folders (<task>/eval/*.csv:
    cells whose code did not change need not be run again to be tabled); where two hold a run of
    the same name, the later one's."""
    by_name: dict[str, Run] = {}
    for out in outs:
        if is_results_folder(out):
            found = [Run(csv.stem, csv) for task in TASKS for csv in (out / task / "eval").glob("*.csv")]
        else:
            found = [Run(p.name, p / "eval.csv") for p in (out / "runs").iterdir() if (p / "done.json").exists()]
        by_name.update((run.name, run) for run in found)
    return sorted(by_name.values(), key=lambda r: r.name)


RECORDED, BEST, WITHOUT = "recorded", "best", "without selection"
"""How a run's evaluations are judged: as its eval.csv records them; with policy selection keeping
the best passing network (the improved preset's rule now: learner.experiment.kept_by, exact for a
run recorded under either rule, and its rows unchanged for one recorded under it); as without
policy selection (the newest network's evaluations)."""


def evaluations(run: Run, up_to: int | None = None, judge: str = RECORDED) -> list[dict[str, str]]:
    """A run's eval.csv rows (up to an episode), judged as `judge` says."""
    rows = read_csv(run.eval_csv)
    if judge == BEST:
        rows = kept_by(rows, "best")
    elif judge == WITHOUT:
        rows = without_selection(rows)
    return [r for r in rows if up_to is None or int(r["episode"]) <= up_to]


def run_figures(rows: list[dict[str, str]]) -> dict[str, object]:
    """The experiment's figures of one run (learner.experiment.run_figures), and its lost starts
    after episode 10 and greedy-action changes over the last three evaluations."""
    changes = [float(r["policy_change"]) for r in rows[-3:] if r.get("policy_change")]
    return {**experiment_run_figures(rows),
            "lost_any_after_10": sum(lost_start(r["eval_terminations"], float(r["eval_mean_abs_d_m"]))
                                     for r in rows if int(r["episode"]) > 10),
            "policy_change_last3": statistics.fmean(changes) if changes else None}


def eval_starts_file(outs: tuple[Path, ...], task: str) -> Path | None:
    """The first of the sweeps' LOS+PID from the evaluation starts (None: none flew it)."""
    return next((path for out in outs if (path := out / "baseline" / f"{task}_eval_starts.json").exists()), None)


def eval_starts_baseline(outs: tuple[Path, ...], task: str) -> dict[str, float]:
    """LOS+PID from the evaluation starts, from the first of the sweeps that flew it."""
    path = eval_starts_file(outs, task)
    if path is not None:
        return json.loads(path.read_text())
    raise SystemExit(f"no {task} baseline/{task}_eval_starts.json in {', '.join(map(str, outs))}: "
                     "run `auv-sil experiment` on the sweep once more to add it")


def same_start_rms(outs: tuple[Path, ...], task: str) -> float:
    return eval_starts_baseline(outs, task)["rms_cross_track_m"]


def group(runs: list[Run], up_to: int | None = None, judge: str = RECORDED) -> dict[str, object]:
    return group_of([evaluations(r, up_to, judge) for r in runs])


def group_of(judged: list[list[dict[str, str]]]) -> dict[str, object]:
    """The figures of a cell: its runs' evaluation rows, however judged."""
    figures = [run_figures(rows) for rows in judged]
    reached = [f["converged"] for f in figures if f["converged"] is not None]
    changes = [f["policy_change_last3"] for f in figures if f["policy_change_last3"] is not None]
    return {"seeds": len(figures), "converged": len(reached),
            "median": statistics.median(reached) if reached else None,
            "range": (min(reached), max(reached)) if reached else None,
            "final_d": statistics.fmean(f["final_d"] for f in figures),
            "final_rms": statistics.fmean(f["final_rms"] for f in figures),
            "lost_last3": sum(f["lost_last3"] for f in figures),
            "lost_after_10": sum(f["lost_any_after_10"] for f in figures),
            "policy_change": statistics.fmean(changes) if changes else None,
            # rudder travel: runs recorded before eval.csv had it have none (then None)
            "final_travel": statistics.fmean(f["final_travel"] for f in figures)
            if figures and all(f["final_travel"] is not None for f in figures) else None}


def converge_text(g: dict[str, object]) -> str:
    if g["median"] is None:
        return "-"
    low, high = g["range"]
    return f"{g['median']:g} [{low}-{high}]"


Sweeps = dict[str, tuple[tuple[Path, ...], str]]  # preset -> (its sources, how its runs are judged)


def preset_tables(sweeps: Sweeps) -> str:
    lines = ["## The improved preset against the bar (seeds 0-9)", "",
             "| task | agent | converged (bar) | median episodes to converge (bar) | final greedy RMS / LOS+PID's, "
             "same starts (bar) | seeds with a lost start in the last 3 evaluations (bar 0) | met | "
             "rudder travel / LOS+PID's, same starts (goal) |",
             "|---|---|---|---|---|---|---|---|"]
    improved, improved_judge = sweeps["improved"]
    for task in TASKS:
        reference = same_start_rms(improved, task)
        travel_reference = eval_starts_baseline(improved, task).get("rudder_travel_deg_s")
        for agent in AGENTS:
            for label, judge in (("", improved_judge), (", without selection", WITHOUT)):
                runs = [r for r in runs_of(*improved) if r.name.startswith(f"{task}__{agent}__")]
                if not runs:
                    continue
                g = group(runs, judge=judge)
                n_bar, median_bar, ratio_bar = TARGETS[(task, agent)]
                ratio = g["final_rms"] / reference
                n_bar = n_bar * g["seeds"] // 10  # the bar is for 10 seeds
                met = (g["converged"] >= n_bar and g["median"] is not None and g["median"] <= median_bar
                       and round(ratio, 2) <= ratio_bar and g["lost_last3"] == 0)
                goal = CALM_GOAL[agent]
                # (eval.csv records the kept policy's rudder only: no figure for the newest network's)
                travel = ("-" if label or g["final_travel"] is None or not travel_reference
                          else f"{g['final_travel'] / travel_reference:.2f} (<= {goal})")
                lines.append(f"| {task} | {agent.upper()}{label} | {g['converged']}/{g['seeds']} (>= {n_bar}) | "
                             f"{converge_text(g)} (<= {median_bar}) | {ratio:.2f} (<= {ratio_bar}) | "
                             f"{g['lost_last3']} | {'yes' if met else 'no'} | {travel} |")
    lines += ["", "## Both presets side by side (the same seeds, budgets and settings otherwise)", "",
              "| task | agent | preset | converged | episodes to converge, median [min-max] | final greedy mean abs d (m) | "
              "final greedy RMS xte (m) | RMS / LOS+PID's | lost start in last 3 | evaluations after episode 10 "
              "with a lost start |", "|---|---|---|---|---|---|---|---|---|---|"]
    for task in TASKS:
        reference = same_start_rms(improved, task)  # LOS+PID does not depend on the agent preset
        for agent in AGENTS:
            for preset, (out, judge) in sweeps.items():
                runs = [r for r in runs_of(*out) if r.name.startswith(f"{task}__{agent}__")]
                if not runs:
                    continue
                g = group(runs, judge=judge)
                lines.append(f"| {task} | {agent.upper()} | {preset} | {g['converged']}/{g['seeds']} | "
                             f"{converge_text(g)} | {g['final_d']:.2f} | {g['final_rms']:.2f} | "
                             f"{g['final_rms'] / reference:.2f} | {g['lost_last3']} | "
                             f"{g['lost_after_10']} |")
        base = eval_starts_baseline(improved, task)
        lines.append(f"| {task} | LOS+PID (evaluation starts) | | | | {base['mean_abs_d_m']:.2f} | "
                     f"{base['rms_cross_track_m']:.2f} | 1.00 | | |")
    return "\n".join(lines) + "\n"


EVAL_COLUMNS = ("episode", "eval_mean_abs_d_m", "eval_rms_cross_track_m", "eval_terminations")


def same_training(improved: tuple[Path, ...], earlier: Path) -> dict[str, tuple[int, int]]:
    """Per agent: (runs of the improved sweep whose eval.csv an earlier sweep without selection
    left in `earlier` (a docs/results/<preset>/ folder), those whose evaluations without
    selection are the earlier run's, value for value). Policy selection leaves training
    unchanged, so they must all be, where both ran the same code."""
    def judged(rows: list[dict[str, str]]) -> list[tuple[str, ...]]:
        return [tuple(r[c] for c in EVAL_COLUMNS) for r in rows]
    counts: dict[str, tuple[int, int]] = {}
    for run in runs_of(*improved):
        task, agent = run.name.split("__")[:2]
        twin = earlier / task / "eval" / f"{run.name}.csv"
        if twin.exists():
            runs, same = counts.get(agent, (0, 0))
            same_rows = judged(evaluations(run, judge=WITHOUT)) == judged(read_csv(twin))
            counts[agent] = (runs + 1, same + same_rows)
    return counts


def selection_table(tuning: Path, references: dict[str, float]) -> str:
    """Policy selection on the tuning seeds: the same runs with and without it."""
    out = tuning / "sel4"
    lines = ["| task (30 episodes) | policy | seeds | converged | episodes to converge, median [min-max] | "
             "final greedy mean abs d (m) | final greedy RMS / LOS+PID's | seeds with a lost start in the last 3 "
             "evaluations | evaluations after episode 10 with a lost start |", "|---|---|---|---|---|---|---|---|---|"]
    for task in TASKS:
        runs = [r for r in runs_of(out) if r.name.startswith(f"{task}__")]
        if not runs:
            continue
        for judge, what in ((WITHOUT, "newest network (no selection)"), (RECORDED, "policy selection, 4 starts")):
            g = group(runs, judge=judge)
            lines.append(f"| {task} | {what} | {g['seeds']} | {g['converged']}/{g['seeds']} | {converge_text(g)} | "
                         f"{g['final_d']:.2f} | {g['final_rms'] / references[task]:.2f} | {g['lost_last3']} | "
                         f"{g['lost_after_10']} |")
    return "\n".join(lines) + "\n"


KEEP_RULES = (("newest", "the newest network that loses no selection start"),
              ("best", "of those, the one with the lowest selection mean abs d"))


def keep_table(sources: dict[str, tuple[Path, ...]], references: dict[str, float]) -> str:
    """The keep rules of policy selection (agent.policy_selection_keep), each cell of each source
    judged both ways from the same runs (learner.experiment.kept_by: exact)."""
    lines = ["| runs | task (30 episodes) | agent | policy kept | seeds | converged | episodes to converge, median "
             "[min-max] | final greedy mean abs d (m) | final greedy RMS / LOS+PID's | seeds with a lost start in "
             "the last 3 evaluations |", "|---|---|---|---|---|---|---|---|---|---|"]
    for label, outs in sources.items():
        for task in TASKS:
            for agent in AGENTS:
                runs = [r for r in runs_of(*outs) if r.name.startswith(f"{task}__{agent}__")]
                if not runs:
                    continue
                seeds = sorted(seed_of(r) for r in runs)
                check_keep_rule(label, runs)
                for keep, what in KEEP_RULES:
                    g = group_of([kept_by(read_csv(r.eval_csv), keep) for r in runs])
                    lines.append(f"| {label} | {task} | {agent.upper()} | {what} | {seeds[0]}-{seeds[-1]} | "
                                 f"{g['converged']}/{g['seeds']} | {converge_text(g)} | {g['final_d']:.2f} | "
                                 f"{g['final_rms'] / references[task]:.2f} | {g['lost_last3']} |")
    return "\n".join(lines) + "\n"


def check_keep_rule(label: str, runs: list[Run]) -> None:
    """Print whether each run (of a sweep: its config.yaml says the rule it ran with; without the
    key, before the rule existed: newest), judged by its own rule, gives its eval.csv back."""
    import yaml
    judged_columns = ("episode", *EVAL_COLUMNS[1:], "policy_episode", "newest_mean_abs_d_m",
                      "newest_rms_cross_track_m", "newest_terminations")
    same = checked = 0
    for run in runs:
        config = run.eval_csv.parent / "config.yaml"
        if not config.exists():
            continue
        rule = yaml.safe_load(config.read_text())["agent"].get("policy_selection_keep") or "newest"
        rows = read_csv(run.eval_csv)
        checked += 1
        same += [[r[c] for c in judged_columns] for r in kept_by(rows, rule)] == [[r[c] for c in judged_columns] for r in rows]
    if checked:
        print(f"{label}, {runs[0].name.rsplit('__', 1)[0]}: {same} of {checked} runs judged by the keep rule "
              "they ran with give their eval.csv back")


def seed_of(run: Run) -> int:
    return int(run.name.split("__seed")[1].split("__")[0])


def tuning_table(tuning: Path, references: dict[str, float]) -> str:
    lines = ["| task | variant | seeds | converged | episodes to converge, median [min-max] | final greedy mean abs d (m) | "
             "final greedy RMS / LOS+PID's | evaluations after episode 10 with a lost start | greedy actions "
             "changed between the last evaluations |", "|---|---|---|---|---|---|---|---|---|"]
    for name, (task, what) in VARIANTS.items():
        out = tuning / name
        if not (out / "runs").exists():
            continue
        episodes = TUNING_EPISODES[task]
        runs = [r for r in runs_of(out) if seed_of(r) in TUNING_SEEDS]
        g = group(runs, up_to=episodes)
        change = "" if g["policy_change"] is None else f"{100 * g['policy_change']:.0f}%"
        if name in OLDER_PROBE:
            change = "n/a (an earlier probe: all of replay)"
        lines.append(f"| {task} ({episodes} episodes) | {what} | {g['seeds']} | {g['converged']}/{g['seeds']} | "
                     f"{converge_text(g)} | {g['final_d']:.2f} | {g['final_rms'] / references[task]:.2f} | "
                     f"{g['lost_after_10']} | {change} |")
    return "\n".join(lines) + "\n"


PROBE_EPISODES = (10, 20, 30)  # greedy evaluations shown: how fast a setting learns, not only where it ends


def probe_table(probes: dict[str, list[Path]]) -> str:
    """Settings tried on the tuning seeds, per task and agent, each with every sweep given for it;
    RMS against LOS+PID from the same sweep's evaluation starts."""
    lines = ["| task | agent | setting | seeds | converged | episodes to converge, median [min-max] | "
             + " | ".join(f"median greedy mean abs d at episode {e} (m)" for e in PROBE_EPISODES)
             + " | final greedy RMS / LOS+PID's | seeds with a lost start in the last 3 evaluations |",
             "|---|---|---|---|---|---|" + "---|" * len(PROBE_EPISODES) + "---|---|"]
    for task in TASKS:
        for agent in AGENTS:
            for label, outs in probes.items():
                runs = [(out, r) for out in outs for r in runs_of(out) if r.name.startswith(f"{task}__{agent}__")]
                if not runs:
                    continue
                g = group([r for _, r in runs])
                ratios = [run_figures(evaluations(r))["final_rms"] / same_start_rms((out,), task) for out, r in runs]
                at = []
                for episode in PROBE_EPISODES:
                    values = [float(row["eval_mean_abs_d_m"]) for _, r in runs for row in evaluations(r)
                              if int(row["episode"]) == episode]
                    at.append(f"{statistics.median(values):.2f}" if len(values) == len(runs) else "-")
                seeds = sorted(seed_of(r) for _, r in runs)
                lines.append(f"| {task} | {agent.upper()} | {label} | {seeds[0]}-{seeds[-1]} | "
                             f"{g['converged']}/{g['seeds']} | {converge_text(g)} | {' | '.join(at)} | "
                             f"{statistics.fmean(ratios):.2f} | {g['lost_last3']} |")
    return "\n".join(lines) + "\n"


def plot_greedy(sweeps: Sweeps) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(len(TASKS), len(AGENTS), figsize=(13, 7), sharey=True, squeeze=False)
    for row, task in enumerate(TASKS):
        for col, agent in enumerate(AGENTS):
            ax = axes[row][col]
            for preset, (out, judge) in sweeps.items():
                curves = [evaluations(r, judge=judge) for r in runs_of(*out)
                          if r.name.startswith(f"{task}__{agent}__")]
                if not curves:
                    continue
                episodes = sorted({int(e["episode"]) for c in curves for e in c})
                values = [[float(e["eval_mean_abs_d_m"]) for c in curves for e in c if int(e["episode"]) == k]
                          for k in episodes]
                quartiles = [statistics.quantiles(v, n=4) if len(v) > 1 else [v[0]] * 3 for v in values]
                line, = ax.plot(episodes, [statistics.median(v) for v in values], marker="o",
                                ls="--" if preset == NO_SELECTION else "-",  # where it is the same, the preset shows through
                                color=COLOURS[preset], label=f"{preset} ({len(curves)} seeds)")
                ax.fill_between(episodes, [q[0] for q in quartiles], [q[2] for q in quartiles],
                                color=line.get_color(), alpha=0.2)
            base = eval_starts_baseline(sweeps["improved"][0], task)
            ax.axhline(base["mean_abs_d_m"], color="k", ls="--", lw=1, label="LOS+PID")
            ax.set_yscale("log")
            ax.set_yticks([1, 2, 5, 10, 20], ["1", "2", "5", "10", "20"])
            ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_title(f"{task}: {agent.upper()}")
            ax.set_xlabel("training episodes")
            if col == 0:
                ax.set_ylabel("greedy evaluation mean |d| (m)")
            ax.legend(fontsize=8)
    fig.suptitle("greedy evaluations every 5 episodes (mean |d| over the two fixed starts), seeds from 0: "
                 "median and interquartile band")
    fig.tight_layout()
    path = RESULTS / "greedy_evaluations.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def copy_sweep(outs: tuple[Path, ...], preset: str) -> None:
    """The sources' runs (eval.csv) under docs/results/<preset>/<task>/eval/, and a sweep's figures
    and summary where one sweep is the only source. With several (cells run again over the
    committed runs of the rest), the figures of a task stay as they were unless the last sweep ran
    every agent on it, and the summary, one experiment's table, is removed: presets.md has them all."""
    runs = {run.name: run.eval_csv.read_bytes() for run in runs_of(*outs)}  # read before anything is removed
    sweeps = [out for out in outs if not is_results_folder(out)]
    for task in TASKS:
        dest = RESULTS / preset / task
        if (dest / "eval").exists():
            shutil.rmtree(dest / "eval")
        (dest / "eval").mkdir(parents=True)
        for name, text in runs.items():
            if name.startswith(f"{task}__"):
                (dest / "eval" / f"{name}.csv").write_bytes(text)
        if not sweeps:
            continue
        last = sweeps[-1]
        ran = {run.name.split("__")[1] for run in runs_of(last) if run.name.startswith(f"{task}__")}
        if len(outs) == 1 or ran == set(AGENTS):
            for figure in ("trajectories", "tracking_error", "cumulative_reward"):
                source = last / f"{figure}_{task}.png"
                if source.exists():
                    shutil.copy(source, dest / source.name)
    for name in ("summary.md", "summary.json", "summary.csv"):
        if len(outs) == 1 and sweeps and (sweeps[0] / name).exists():
            shutil.copy(sweeps[0] / name, RESULTS / preset / name)
        elif len(outs) > 1:
            (RESULTS / preset / name).unlink(missing_ok=True)


def fill(path: Path, name: str, text: str) -> None:
    """Put `text` between the markers <!-- name --> and <!-- /name --> of a markdown file."""
    page = path.read_text()
    begin, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    if begin not in page or end not in page:
        raise SystemExit(f"{path}: no {begin} ... {end} markers")
    head, rest = page.split(begin, 1)
    path.write_text(head + begin + "\n" + text.strip() + "\n" + end + rest.split(end, 1)[1])


def fill_results(name: str, text: str) -> None:
    """`fill` the page of docs/results that holds the <!-- name --> markers: the main page, or
    the appendix page a table's history moved to."""
    pages = [RESULTS / "README.md", *sorted((RESULTS / "appendix").glob("*.md"))]
    holder = next((p for p in pages if f"<!-- {name} -->" in p.read_text()), pages[0])
    fill(holder, name, text)


def firmware_results(outs: list[Path]) -> None:
    """Sweeps' policies judged through the firmware (`auv-sil experiment --evaluate` --outs),
    merged cell by cell: a later evaluation's (task, agent) rows over an earlier's, e.g. the
    agents evaluated again after their preset changed over the others' earlier flights (one
    physics world per task: the runs' configs differ in their agents only)."""
    import csv

    from auv_sil_cli.firmware_eval import firmware_table

    cells: dict[tuple[str, str], list[dict[str, str]]] = {}
    for out in outs:
        csv_file = out / "firmware.csv"
        if not csv_file.is_file():
            raise SystemExit(f"--firmware {out}: no firmware.csv there (an `experiment --evaluate` --out)")
        rows = list(csv.DictReader(csv_file.open()))
        for key in dict.fromkeys((r["task"], r["agent"]) for r in rows):
            cells[key] = [r for r in rows if (r["task"], r["agent"]) == key]
    order = [(t, a) for t in TASKS for a in ("los-pid", *AGENTS) if (t, a) in cells]
    rows = [row for key in order for row in cells[key]]
    table = firmware_table(rows)
    (RESULTS / "firmware").mkdir(exist_ok=True)
    with open(RESULTS / "firmware" / "firmware.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (RESULTS / "firmware" / "firmware.md").write_text(table + "\n")
    for page in (REPO / "docs" / "firmware.md", REPO / "README.md"):
        fill(page, "firmware", table)
    fill_results("firmware", table)
    print(table)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--improved", metavar="SOURCE[,SOURCE...]",
                        help="the improved preset's report sweep (with --paper); several: merged by run, a later "
                        "one's run over an earlier's (e.g. docs/results/improved,SWEEP: cells run again over the rest)")
    parser.add_argument("--paper", metavar="SOURCE[,SOURCE...]", help="the paper preset's, likewise (with --improved), "
                        "e.g. docs/results/paper itself where the paper preset's code did not change")
    parser.add_argument("--tuning", type=Path, help="the tuning sweeps (unset: their tables stay as they are)")
    parser.add_argument("--compare", type=Path, help="docs/results/improved/ of an earlier sweep without selection")
    parser.add_argument("--probe", action="append", default=[], metavar="LABEL=SWEEP[,SWEEP...]",
                        help="a setting tried on the tuning seeds and the sweeps that ran it (repeatable)")
    parser.add_argument("--probe-table", default="probes", metavar="NAME",
                        help="where the --probe table goes: NAME.md and the <!-- NAME --> markers of the "
                        "results page (default probes; another name keeps the probes table as it is)")
    parser.add_argument("--keep", action="append", default=[], metavar="LABEL=SOURCE[,SOURCE...]",
                        help="runs with policy selection, judged by each keep rule (repeatable; with --improved)")
    parser.add_argument("--firmware", metavar="DIR[,DIR...]",
                        help="`experiment --evaluate ... --firmware` --outs, merged cell by cell (a later one's "
                        "(task, agent) over an earlier's): their flights into docs/results/firmware/ and the table "
                        "between the <!-- firmware --> markers of docs/firmware.md, docs/results and README.md")
    args = parser.parse_args()
    if args.firmware is not None:
        firmware_results([Path(d) for d in args.firmware.split(",")])
        if args.improved is None and not args.probe:
            return
    keeps: dict[str, tuple[Path, ...]] = {}
    for keep in args.keep:
        label, sep, outs = keep.partition("=")
        if not sep or not outs:
            parser.error(f"--keep {keep!r}: expected LABEL=SOURCE[,SOURCE...]")
        keeps[label] = tuple(Path(o) for o in outs.split(","))
    if keeps and args.improved is None:
        parser.error("--keep needs --improved (its LOS+PID from the evaluation starts)")
    probes: dict[str, list[Path]] = {}
    for probe in args.probe:
        label, sep, outs = probe.partition("=")
        if not sep or not outs:
            parser.error(f"--probe {probe!r}: expected LABEL=SWEEP[,SWEEP...]")
        probes[label] = [Path(o) for o in outs.split(",")]
    if (args.improved is None) != (args.paper is None):
        parser.error("--improved and --paper go together (neither: only the --probe table is written)")
    if args.improved is None and not probes:
        parser.error("nothing to write: give --improved and --paper, --probe or --firmware")
    if probes:
        table = probe_table(probes)
        (RESULTS / f"{args.probe_table}.md").write_text(table)
        fill_results(args.probe_table, table)
        print(table)
    if args.improved is None:
        return
    improved = tuple(Path(o) for o in args.improved.split(","))
    paper = tuple(Path(o) for o in args.paper.split(","))
    for out in improved + paper:
        if not (out / "runs").is_dir() and not is_results_folder(out):
            parser.error(f"{out}: neither a sweep (runs/) nor a results folder (<task>/eval/)")
    for task in TASKS:
        if eval_starts_file(improved, task) is None:
            parser.error(f"--improved: no baseline/{task}_eval_starts.json in any sweep of it (run `auv-sil "
                         "experiment` on the sweep once more to add LOS+PID from the evaluation starts)")
    sweeps: Sweeps = {"improved": (improved, BEST), NO_SELECTION: (improved, WITHOUT), "paper": (paper, RECORDED)}
    for preset in ("improved", "paper"):
        if [o.resolve() for o in sweeps[preset][0]] != [RESULTS / preset]:  # that alone is what would be written
            copy_sweep(sweeps[preset][0], preset)
    presets = preset_tables(sweeps)
    (RESULTS / "presets.md").write_text(presets)
    bar, side_by_side = presets.split("## ")[1:]  # the two sections, each "title\n\ntable"
    fill_results("bar", bar.split("\n", 1)[1])
    fill_results("side-by-side", side_by_side.split("\n", 1)[1])
    if args.tuning:
        references = {task: same_start_rms(improved, task) for task in TASKS}  # LOS+PID does not learn
        tuning = tuning_table(args.tuning, references)
        (RESULTS / "tuning.md").write_text(tuning)
        fill_results("tuning", tuning)
        selection = selection_table(args.tuning, references)
        (RESULTS / "selection.md").write_text(selection)
        fill_results("selection", selection)
    if keeps:
        references = {task: same_start_rms(improved, task) for task in TASKS}  # LOS+PID does not learn
        table = keep_table(keeps, references)
        (RESULTS / "keep.md").write_text(table)
        fill_results("keep", table)
        print(table)
    if args.compare:
        for agent, (runs, same) in same_training(improved, args.compare).items():
            print(f"{agent}: {same} of {runs} runs judged without selection exactly as in {args.compare}")
    fill(REPO / "README.md", "bar", bar.split("\n", 1)[1])
    print(plot_greedy(sweeps))
    print((RESULTS / "presets.md").read_text())
    if args.tuning:
        print((RESULTS / "tuning.md").read_text())


if __name__ == "__main__":
    main()
