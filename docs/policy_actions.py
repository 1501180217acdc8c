#!/usr/bin/env python
"""Which rudder a run's kept policy picks, and how close its runner-up is (docs/results, "DQNH:
two gradient steps per update").

For each run directory (its `config.yaml` and `checkpoint.pt`), over the last 10,000 states the
replay holds (where the training policy went most recently): the share of states on which the
kept policy's greedy rudder is the full one (+-20 deg by default), the smallest one (+-5 deg) and
0 deg, and on which the runner-up action turns the same way as the chosen one, with the median
gap between the two best Q-values as a fraction of the spread of them all. Several runs: their
shares are averaged.

    python docs/policy_actions.py SWEEP/runs/sinusoid__dqnh__seed*
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from auv_sil.config import ConfigError, load_config  # noqa: E402
from learner import checkpoint  # noqa: E402
from learner.dqn import paired  # noqa: E402
from learner.training import new_agent  # noqa: E402

RECENT_STATES = 10_000


def shares(run: Path) -> dict[str, float]:
    """The kept policy's greedy-action shares over the run's most recent replay states."""
    config = load_config(run / "config.yaml")
    agent = new_agent(config)
    payload = checkpoint.read(run / "checkpoint.pt", agent)
    agent.load_state_dict(payload["agent"])
    policy = paired(payload["policy"]["network"])  # the kept policy, else the newest network
    q = agent.q_values(agent.replay.recent_states(RECENT_STATES), policy)  # the replay is a ring
    rudder = np.asarray(agent.cfg.rudder_actions_deg)
    full, small = np.abs(rudder).max(), np.abs(rudder[rudder != 0]).min()
    order = np.argsort(q, axis=1)
    best, second = rudder[order[:, -1]], rudder[order[:, -2]]
    sorted_q = np.take_along_axis(q, order, axis=1)
    spread = np.maximum(sorted_q[:, -1] - sorted_q[:, 0], 1e-12)
    return {f"full (+-{full:g} deg)": float(np.mean(np.abs(best) == full)),
            f"small (+-{small:g} deg)": float(np.mean(np.abs(best) == small)),
            "neutral (0 deg)": float(np.mean(best == 0)),
            "runner-up turns the same way": float(np.mean(np.sign(best) == np.sign(second))),
            "median gap / spread": float(np.median((sorted_q[:, -1] - sorted_q[:, -2]) / spread))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (each with config.yaml, checkpoint.pt)")
    args = parser.parse_args()
    per_run = []
    for run in args.runs:
        try:
            figures = shares(run)
        except (ConfigError, checkpoint.CheckpointError) as err:  # they name the file
            print(f"policy_actions: {err}", file=sys.stderr)
            raise SystemExit(2) from None
        per_run.append(figures)
        print(run.name, "  ".join(f"{k} {v:.3f}" for k, v in figures.items()))
    if len(per_run) > 1:
        print(f"mean of {len(per_run)}", "  ".join(f"{k} {np.mean([f[k] for f in per_run]):.3f}" for k in per_run[0]))


if __name__ == "__main__":
    main()
