"""`auv-sil export`: a run's kept policy out of its checkpoint into a policy file (auv_sil/policy_file.py)."""

from __future__ import annotations

import csv
import subprocess
from pathlib import Path
from typing import Any

from auv_sil.config import ConfigError, load_config
from auv_sil.policy_file import Policy, config_sha256
from autopilot_bridge.features import state_names
from learner import checkpoint as checkpoints
from learner.checkpoint import CheckpointError
from learner.dqn import paired
from learner.training import CHECKPOINT, kept_rule, new_agent


def run_files(source: Path) -> tuple[Path, Path]:
    """(checkpoint, config.yaml) of a run directory or of a checkpoint file in one."""
    checkpoint = source / CHECKPOINT if source.is_dir() else source
    config_file = checkpoint.parent / "config.yaml"
    if not checkpoint.is_file():
        raise CheckpointError(f"{source}: no {CHECKPOINT} there (not a run directory or checkpoint)")
    if not config_file.is_file():
        raise CheckpointError(f"{checkpoint}: no config.yaml beside it (the config it was trained with)")
    return checkpoint, config_file


def policy_from_checkpoint(checkpoint: Path, config_file: Path, overrides: list[str] | tuple[str, ...] = ()) -> tuple[Policy, Any]:
    """The checkpoint's policy (the kept one with policy selection, else the newest network) as
    a Policy carrying its run's config; and that config (with `overrides`, e.g. `learn --eval`'s)."""
    config = load_config(config_file, overrides)
    agent = new_agent(config)
    payload = checkpoints.read(checkpoint, agent)
    config_yaml = config_file.read_text()
    provenance = {"source": str(checkpoint), "config_sha256": config_sha256(config_yaml),
                  "commit": _commit(), "episode": payload["policy"]["episode"],
                  "agent": config.agent.kind, "seed": config.agent.seed,
                  "evaluation": _evaluation(checkpoint.parent / "eval.csv", payload["policy"]["episode"])}
    task, extended = config.path.task, config.guidance.extended_state
    policy = Policy(paired(payload["policy"]["network"]), agent.input_scale, tuple(config.agent.rudder_actions_deg),
                    task, extended, tuple(state_names(task, extended)), config_yaml, provenance,
                    kept_rule(payload, agent))
    return policy, config


def _commit() -> str:
    """The commit of this code (the exporter's), or '' outside a git checkout."""
    try:
        done = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                              text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return ""
    return done.stdout.strip() if done.returncode == 0 else ""


def _evaluation(path: Path, episode: int) -> dict[str, Any] | None:
    """The greedy evaluation eval.csv has of the network of `episode` (the policy), if any."""
    if not path.is_file():
        return None
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("policy_episode") == str(episode)]
    if not rows:
        return None
    row = rows[-1]
    keys = ("eval_mean_abs_d_m", "eval_rms_cross_track_m", "eval_terminations",
            "eval_rudder_travel_deg_s", "eval_rudder_reversals_per_min")
    return {"after_episode": int(row["episode"]), **{k: row[k] for k in keys if row.get(k) not in (None, "")}}


__all__ = ["run_files", "policy_from_checkpoint", "CheckpointError", "ConfigError"]
