"""`auv-sil learn`: DQNE / DQNH / DQNHE over the live MAVLink loop, top to bottom.

One step: observe state s (bridge) -> epsilon-greedy action (agent) -> rudder angle -> bridge.step
(MAVLink) -> s', environment reward R, termination -> store (s, a, R, s', done) -> status to the
station -> (lockstep: wait for the trainer's verdict on this step) -> credit human rewards to the
transitions they judge (by vehicle time) -> one gradient step. The reward the agent learns from
is chosen at sample time (agent.kind: env, human or both), so late human reward still counts.

Run directory `runs/<task>__<agent>__<seed>__<time>/`: config.yaml (as resolved), metrics.csv (one
row per episode), human_feedback.jsonl, learner.tlog, checkpoint.pt (atomic; every
`episode.checkpoint_every` episodes, at the end, on SIGINT/SIGTERM and on the station's request).
An interrupted episode is not resumed mid-way: its stored transitions are kept and `--resume`
starts the next episode from the same start conditions and noise seed it would have had.
A stop during a greedy evaluation gives the evaluation up (nothing of it is kept) and `--resume`
flies it again before the next episode.
"""

from __future__ import annotations

import csv
import logging
import math
import signal
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from auv_sil import feedback, numerics
from auv_sil.config import ConfigError, dump_config
from auv_sil.greedy import GreedyRule
from auv_sil.recording import Recorder, part_path, recording_id_for
from autopilot_bridge.bridge import Bridge
from auv_sil.errors import RuntimeFailure
from autopilot_bridge.controllers import LosPid
from autopilot_bridge.link import LinkError
from autopilot_bridge.episodes import (EVAL_NOISE_SEED, SELECTION_NOISE_SEED, becomes_policy, fixed_start_poses,
                                       fly_episode, lost_start, selection_start_poses, start_pose, termination)
from autopilot_bridge.features import state_dim, state_scale
from learner import checkpoint as checkpoints
from learner.checkpoint import CheckpointError
from learner.credit import HumanCredit, apply_human_reward
from learner.dqn import DQNAgent, copy_params, paired
from learner.runs import run_name  # noqa: F401 (re-exported)
from learner.station_link import StationLink
from autopilot_bridge.rudder_activity import rudder_activity

log = logging.getLogger("learner")


class EvaluationStopped(Exception):
    """A stop asked for during an evaluation: the evaluation is given up (nothing of it is kept
    or written) and flown again, whole, by `--resume`."""

METRICS = ["episode", "steps", "termination", "mean_abs_d_m", "rms_cross_track_m", "env_return",
           "human_count", "human_sum", "epsilon", "mean_loss", "wall_s", "steps_per_s",
           "rudder_travel_deg_s", "rudder_reversals_per_min"]
"""metrics.csv columns: one row per training episode (epsilon-greedy: its rudder figures include
the exploration's)."""
GREEDY_RULES = ["episode", "policy_episode", "greedy_rule", "mean_abs_d_m", "rms_cross_track_m",
                "rudder_travel_deg_s", "rudder_reversals_per_min", "terminations", "steps", "eligible", "chosen"]
"""greedy_rules.csv columns (agent.greedy_rule_candidates): one row per rule the kept network
(trained up to policy_episode) flew from the selection starts after the last episode; eligible:
it lost no start and tracked within greedy_rule_tolerance of the config's rule (the first row);
chosen: the one the policy flies from then on. steps: the steps flown (0 for the config's rule on a
lockstep simulator: its figures are the kept network's own selection flight's)."""
CHECKPOINT = "checkpoint.pt"
TERMINAL = ("path_end", "corridor", "geofence")
EVALS = ["episode", "eval_mean_abs_d_m", "eval_rms_cross_track_m", "eval_terminations", "eval_steps",
         "policy_change", "policy_episode", "selection_mean_abs_d_m", "selection_terminations", "selection_steps",
         "newest_mean_abs_d_m", "newest_rms_cross_track_m", "newest_terminations",
         "eval_rudder_travel_deg_s", "eval_rudder_reversals_per_min", "eval_greedy_rule"]
"""eval.csv columns. The eval_ columns judge the policy: the newest network, or with
agent.policy_selection_starts the kept one (agent.policy_selection_keep), trained up to episode
`policy_episode`. The selection_
columns are the newest network's episodes from the selection starts (blank without selection);
the newest_ columns its evaluation from the same starts as eval_, when the policy is an older
network (else blank: eval_ is the newest's): exactly what the run would report without
selection, whose training it leaves unchanged (no status goes to the station in greedy
episodes; the station link is kept alive through them). selection_steps counts both.
The _steps columns count the steps flown: a selection stops at the first start its network loses
(selection_terminations then lists the starts flown), and on a lockstep simulator a kept policy
unchanged since the previous evaluation is not flown again (eval_steps 0, the figures as before).
eval_greedy_rule: the rule the policy flew (auv_sil/greedy.py): the config's, or from the
evaluation after the last episode on the one its learner chose (agent.greedy_rule_candidates;
that choice's flights are in selection_steps).
policy_change: the fraction of recent states (every 5th of the last 10,000 stored: where the
current policy goes) whose greedy action under the newest network differs from the previous
evaluation's (blank at the first evaluation and after a resume): how much training moved the
policy between the two evaluations where it matters."""


def new_agent(config: Any) -> DQNAgent:
    """The untrained agent the config describes (what a checkpoint for it must fit)."""
    task, extended = config.path.task, config.guidance.extended_state
    return DQNAgent(config.agent, state_dim(task, extended), state_scale(task, extended))


@dataclass
class EpisodeStats:
    abs_d: list[float] = field(default_factory=list)
    truth_xte_sq: list[float] = field(default_factory=list)
    env_return: float = 0.0
    losses: list[float] = field(default_factory=list)
    human_count: int = 0
    human_sum: float = 0.0
    rudder_commanded: list[float] = field(default_factory=list)
    """The rudder sent at each step (after the safety limits), rad."""


class Learner:
    """Owns the bridge, the agent, the station link and the run directory."""

    def __init__(self, config: Any, run_dir: Path, master: str | None = None,
                 station: str | None = None, resume: bool = False):
        self.config = config
        self.run_dir = run_dir
        run_dir.mkdir(parents=True, exist_ok=True)
        self.agent = new_agent(config)
        self.credit = HumanCredit.from_config(config.agent)
        self.start_rng = np.random.default_rng(config.episode.seed)
        self.episode = 0
        self.stop_requested = False
        self.verdicts_missed = 0
        self.clock_anomalies = 0  # steps over which the vehicle clock did not advance
        self.link_losses = 0
        self.params_at_last_eval: Any = None  # the network the previous evaluation judged (policy_change)
        self.policy_episode: int | None = None  # the kept policy's episode (None: the newest network)
        self.policy_params: Any = None  # its network, with policy selection
        self.policy_selection_d: float | None = None  # its mean |d| from the selection starts (None: unknown)
        self.policy_rule: GreedyRule | None = None  # the greedy rule chosen for it (None: the config's)
        self.policy_evaluation: tuple[tuple[int, str], dict[str, Any]] | None = None  # ((episode, rule), figures)
        self.policy_selection_flight: dict[str, Any] | None = None  # the kept network's selection flight (this process's)
        self.episodes_planned: int | None = None  # run()'s episodes: the last one ends with the rule's choice
        self._checkpointed: tuple[int, int, int] | None = None  # (episode, steps, updates) on disk
        self.paused_s = 0.0  # vehicle time spent paused (no learning)
        self.longest_transition_s = 0.0  # vehicle time one stored transition spans (never a pause)
        if resume:
            self._restore(checkpoints.read(run_dir / CHECKPOINT, self.agent, kind=config.agent.kind))
        else:
            # the agent's preset values written out: what this run learned with, whatever the preset says later
            dump_config(replace(config, agent=self.agent.cfg), run_dir / "config.yaml")
        self.bridge = Bridge(config, master, str(run_dir / "learner.tlog"))
        self.recorder = Recorder.open(config.recording, recording_id_for(run_dir), "learner",
                                      save_path=part_path(run_dir, "learner"), name=run_dir.name,
                                      control_period_s=config.link.control_period_s)
        self.recorder.log_path(self.bridge.path)
        self.station = None
        if config.trainer.kind != "none":
            self.station = StationLink(config.trainer, station or config.trainer.learner_endpoint,
                                       config.link.system_id, config.link.component_id,
                                       run_dir / "human_feedback.jsonl")
        self.metrics_file, self.metrics = open_rows(run_dir / "metrics.csv", METRICS)

    # ----------------------------------------------------------------- checkpoints
    def checkpoint(self) -> None:
        """Write the checkpoint, unless the one on disk already holds this state (the periodic
        one of the last episode, then the final one: one file, one event)."""
        state = (self.episode, self.agent.steps, self.agent.updates)
        if state == self._checkpointed and (self.run_dir / CHECKPOINT).exists():
            return
        self._checkpointed = state
        checkpoints.write(self.run_dir / CHECKPOINT, checkpoints.snapshot(
            self.config, self.episode, self.agent, self.credit, self.start_rng,
            policy=None if self.policy_episode is None
            else (self.policy_episode, self.policy_params, self.policy_selection_d,
                  "" if self.policy_rule is None else str(self.policy_rule))))
        log.info("checkpoint written after episode %d", self.episode)
        self.recorder.log_event(f"checkpoint after episode {self.episode}")

    def _restore(self, payload: dict[str, Any]) -> None:
        """Apply a checkpoint that checkpoints.read validated against this agent."""
        self.agent.load_state_dict(payload["agent"])
        self.credit.load_state_dict(payload["credit"])
        self.start_rng.bit_generator.state = payload["start_rng"]
        self.episode = payload["episode"]
        policy = payload["policy"]
        if policy["kept"]:
            self.policy_episode, self.policy_params = policy["episode"], paired(policy["network"])
            self.policy_selection_d = policy["selection_mean_abs_d_m"]
            self.policy_rule = GreedyRule.parse(policy["greedy_rule"]) if policy["greedy_rule"] else None

    # ----------------------------------------------------------------- loop
    def run(self, episodes: int) -> dict[str, Any]:
        started = time.monotonic()
        self.episodes_planned = episodes
        rows: list[dict[str, Any]] = []
        failure: RuntimeFailure | None = None
        try:
            try:
                self.bridge.connect()
            except LinkError:
                if not self.stop_requested:
                    raise
                log.info("stopped while connecting to the vehicle")  # (it may be stopping too)
            self.recorder.log_event(f"learner {self.config.agent.kind} connected "
                                    f"({'lockstep' if self.bridge.lockstep else 'real time'})")
            if self.station is not None and not self.station.wait_heard(self.config.trainer.connect_timeout_s):
                log.warning("no ground station heard within %gs: training without it",
                            self.config.trainer.connect_timeout_s)
            if self.evaluation_pending():  # stopped during it: flown again before training goes on
                self.evaluate_now()
            while self.episode < episodes and not self.stop_requested:
                row = self.run_episode_through_link_loss(self.episode + 1)
                if row is None:  # interrupted mid-episode
                    break
                self.episode += 1
                self.metrics.writerow(row)
                rows.append(row)
                self.recorder.log_episode_end(row["episode"], row["mean_abs_d_m"], env_return=row["env_return"],
                                              steps=row["steps"], termination=row["termination"],
                                              rudder_travel_deg_s=row["rudder_travel_deg_s"])
                log.info("episode %d/%d: %d steps (%s), mean|d| %.2f m, eps %.2f, %.0f steps/s",
                         row["episode"], episodes, row["steps"], row["termination"],
                         row["mean_abs_d_m"], row["epsilon"], row["steps_per_s"])
                if self.evaluation_due():
                    self.evaluate_now()
                if self.episode % self.config.episode.checkpoint_every == 0:
                    self.checkpoint()
            self.checkpoint()
        except RuntimeFailure as err:  # a refusing vehicle: keep what finished, say why
            failure = err
            self.checkpoint()
        finally:
            self.close()
        summary = self._summary(rows, started)
        if failure is not None:
            summary["error"] = str(failure)
            raise RuntimeFailure(str(failure), summary) from None
        return summary

    def _summary(self, rows: list[dict[str, Any]], started: float) -> dict[str, Any]:
        return {
            "command": "learn", "agent": self.config.agent.kind, "task": self.config.path.task,
            "run_dir": str(self.run_dir), "episodes_done": self.episode,
            "interrupted": self.stop_requested, "lockstep": self.bridge.lockstep,
            "real_vehicle": self.bridge.real_vehicle,
            "final_mean_abs_d_m": rows[-1]["mean_abs_d_m"] if rows else None,
            "policy_episode": self.judged_episode,
            "best_mean_abs_d_m": min((r["mean_abs_d_m"] for r in rows), default=None),
            "steps": self.agent.steps, "updates": self.agent.updates,
            "human_refused": self.station.refused if self.station else 0,
            "verdicts_missed": self.verdicts_missed, "link_losses": self.link_losses,
            "clock_anomalies": self.clock_anomalies,
            "paused_s": round(self.paused_s, 2), "longest_transition_s": round(self.longest_transition_s, 3),
            "station_losses": self.station.station_losses if self.station else 0,
            "station_reconnects": self.station.reconnects if self.station else 0,
            "estimator": self.bridge.estimator_summary(),
            "blas_core": numerics.blas_core(),  # runs repeat bit for bit on the same kernel
            "wall_time_s": round(time.monotonic() - started, 2),
        }

    def run_episode_through_link_loss(self, episode: int) -> dict[str, Any] | None:
        """Run an episode; on link loss stop learning, keep all state, wait for the vehicle,
        reconnect and run the episode again from its start (its stored transitions are kept)."""
        while True:
            try:
                return self.run_episode(episode)
            except LinkError as err:
                if self.stop_requested:  # stopping anyway (the vehicle may be going too): no retry
                    log.info("link lost while stopping (%s)", err)
                    return None
                log.warning("link lost (%s): learning stopped, state kept; waiting up to %gs for "
                            "the vehicle", err, self.config.link.reconnect_timeout_s)
                self.link_losses += 1
                self.checkpoint()
                self._reconnect()

    def _reconnect(self) -> None:
        deadline = time.monotonic() + self.config.link.reconnect_timeout_s
        link = self.bridge.link
        while not self.stop_requested:
            link.link_up = False
            try:
                link.wait_vehicle(timeout_s=2.0)
                self.bridge.connect()
                log.warning("vehicle back: learning resumes at episode %d", self.episode + 1)
                return
            except LinkError:
                if time.monotonic() > deadline:
                    raise
                if self.station is not None:
                    self.station.poll(0.0)

    def evaluation_due(self) -> bool:
        every = self.config.episode.eval_every
        return bool(every and self.episode and self.episode % every == 0)

    def evaluation_pending(self) -> bool:
        """An evaluation due after the last episode done that eval.csv does not hold (the run was
        stopped during it)."""
        if not self.evaluation_due():
            return False
        path = self.run_dir / "eval.csv"
        if not path.exists():
            return True
        with open(path, newline="") as f:
            return all(int(row["episode"]) != self.episode for row in csv.DictReader(f))

    def evaluate_now(self) -> dict[str, Any] | None:
        """Policy selection (if on), then the policy's greedy evaluation from the fixed starts (and
        the newest network's, when the policy is an older one); a row of eval.csv. None: stopped
        during it (a real-time evaluation lasts minutes), nothing of it kept; `--resume` flies it."""
        if self.station is not None:
            self.station.set_state(feedback.EVALUATING)
        kept = (self.policy_episode, self.policy_params, self.policy_selection_d, self.policy_rule,
                self.policy_selection_flight)
        try:
            selection = self._select_policy()
            rule_rows = self._choose_greedy_rule() if self.episode == self.episodes_planned else []
            if rule_rows:
                selection["selection_steps"] += sum(r["steps"] for r in rule_rows)
            newest_is_policy = self.judged_episode == self.episode
            judged = self._policy_evaluation(self.agent.params if newest_is_policy else self.policy_params)
            newest = {} if newest_is_policy else self._evaluation(self.agent.params)
        except EvaluationStopped:
            (self.policy_episode, self.policy_params, self.policy_selection_d, self.policy_rule,
             self.policy_selection_flight) = kept
            log.info("stopped during the evaluation after episode %d: given up, --resume flies it again",
                     self.episode)
            return None
        finally:
            if self.station is not None:
                self.station.set_state(feedback.LEARNING)
        for rule_row in rule_rows:
            append_row(self.run_dir / "greedy_rules.csv", GREEDY_RULES, rule_row)
        if newest:
            selection["selection_steps"] += newest["steps"]
        row = {"episode": self.episode,
               "eval_mean_abs_d_m": judged["mean_abs_d_m"], "eval_rms_cross_track_m": judged["rms_cross_track_m"],
               "eval_terminations": judged["terminations"], "eval_steps": judged["steps"],
               "policy_change": self._policy_change(),
               "policy_episode": self.judged_episode, **selection,
               "newest_mean_abs_d_m": newest.get("mean_abs_d_m", ""),
               "newest_rms_cross_track_m": newest.get("rms_cross_track_m", ""),
               "newest_terminations": newest.get("terminations", ""),
               "eval_rudder_travel_deg_s": judged["rudder_travel_deg_s"],
               "eval_rudder_reversals_per_min": judged["rudder_reversals_per_min"],
               "eval_greedy_rule": str(self.greedy_rule)}
        append_row(self.run_dir / "eval.csv", EVALS, row)
        log.info("greedy evaluation after episode %d: mean|d| %.2f m", self.episode, row["eval_mean_abs_d_m"])
        return row

    @property
    def judged_episode(self) -> int:
        """The episode whose network is the policy now: the kept one's, else the newest's."""
        return self.episode if self.policy_episode is None else self.policy_episode

    @property
    def greedy_rule(self) -> GreedyRule:
        """The greedy rule the policy flies: the one chosen for it, else the config's."""
        return self.agent.cfg.greedy_rule if self.policy_rule is None else self.policy_rule

    def _policy_evaluation(self, params: Any) -> dict[str, Any]:
        """The policy's evaluation. On a lockstep simulator a kept policy unchanged since the
        previous evaluation is not flown again: the starts, noise seeds and simulator steps are
        fixed, so it would fly them the same (it did, in all 95 repeats of a 40-run sweep before
        this); the figures are the previous ones, with 0 steps flown. A real vehicle flies it."""
        cached, key = self.policy_evaluation, (self.judged_episode, str(self.greedy_rule))
        if self.bridge.lockstep and cached is not None and cached[0] == key:
            return {**cached[1], "steps": 0}
        judged = self._evaluation(params, self.greedy_rule)
        self.policy_evaluation = (key, judged)
        return judged

    def _evaluation(self, params: Any, rule: GreedyRule | None = None) -> dict[str, Any]:
        """The greedy episodes of `params` (by `rule`, default the config's) from the fixed
        evaluation starts, summed up."""
        poses = fixed_start_poses(self.bridge.path, self.config.episode, self.config.episode.eval_starts)
        return self._fly_greedy(poses, EVAL_NOISE_SEED, params, rule=rule)

    def _select_policy(self) -> dict[str, Any]:
        """Fly the newest network greedily from the selection starts and keep it as the policy
        if it loses none of them (and, keeping the best, flies them no worse than the kept one
        did); the selection columns of EVALS."""
        count = self.agent.cfg.policy_selection_starts
        if not count:
            return {"selection_mean_abs_d_m": "", "selection_terminations": "", "selection_steps": ""}
        poses = selection_start_poses(self.bridge.path, self.config.episode, count)
        flown = self._fly_greedy(poses, SELECTION_NOISE_SEED, self.agent.params, stop_at_lost=True)
        if becomes_policy(flown["terminations"], flown["mean_abs_d_m"], self.policy_selection_d,
                          self.agent.cfg.policy_selection_keep):
            self.policy_episode, self.policy_params = self.episode, copy_params(self.agent.params)
            self.policy_selection_d, self.policy_rule = flown["mean_abs_d_m"], None
            self.policy_selection_flight = flown
        log.info("policy selection after episode %d: mean|d| %.2f m (%s); policy: episode %s", self.episode,
                 flown["mean_abs_d_m"], flown["terminations"], self.policy_episode)
        return {"selection_mean_abs_d_m": flown["mean_abs_d_m"], "selection_terminations": flown["terminations"],
                "selection_steps": flown["steps"]}

    def _choose_greedy_rule(self) -> list[dict[str, Any]]:
        """After the last episode: the kept network flown from the selection starts by the
        config's greedy rule and by each of agent.greedy_rule_candidates; the policy keeps the
        calmest (least rudder travel; the first of ties, the config's rule first) of those that
        lose no start and track within greedy_rule_tolerance of the config's rule. The figures
        are greedy_rules.csv's rows, returned (none: nothing to choose)."""
        cfg = self.agent.cfg
        if not cfg.greedy_rule_candidates or not cfg.policy_selection_starts or self.policy_episode is None:
            return []
        rules = [cfg.greedy_rule]
        rules += [r for r in map(GreedyRule.parse, cfg.greedy_rule_candidates) if r not in rules]
        poses = selection_start_poses(self.bridge.path, self.config.episode, cfg.policy_selection_starts)
        # the config's rule is what selection flew the kept network by, from these starts: on a
        # lockstep simulator that flight's figures stand (the same network, starts, noise seeds
        # and steps fly the same), with 0 steps flown; after a resume it is flown again
        again = self.policy_selection_flight if self.bridge.lockstep else None
        flown = [{**again, "steps": 0} if i == 0 and again is not None else
                 self._fly_greedy(poses, SELECTION_NOISE_SEED, self.policy_params, stop_at_lost=True, rule=rule)
                 for i, rule in enumerate(rules)]
        limit = flown[0]["mean_abs_d_m"] * (1 + cfg.greedy_rule_tolerance)
        eligible = [i for i, f in enumerate(flown)
                    if i == 0 or (not lost_start(f["terminations"], f["mean_abs_d_m"]) and f["mean_abs_d_m"] <= limit)]
        chosen = min(eligible, key=lambda i: flown[i]["rudder_travel_deg_s"])
        self.policy_rule = rules[chosen]
        rows = [{"episode": self.episode, "policy_episode": self.policy_episode, "greedy_rule": str(rule),
                 "mean_abs_d_m": f["mean_abs_d_m"], "rms_cross_track_m": f["rms_cross_track_m"],
                 "rudder_travel_deg_s": f["rudder_travel_deg_s"],
                 "rudder_reversals_per_min": f["rudder_reversals_per_min"], "terminations": f["terminations"],
                 "steps": f["steps"], "eligible": int(i in eligible), "chosen": int(i == chosen)}
                for i, (rule, f) in enumerate(zip(rules, flown))]
        log.info("greedy rule after episode %d: %s (%s)", self.episode, self.policy_rule,
                 ", ".join(f"{r} {f['mean_abs_d_m']:.2f} m {f['rudder_travel_deg_s']:.2f} deg/s" for r, f in zip(rules, flown)))
        return rows

    def _fly_greedy(self, poses: list[Any], noise_seed: int, params: Any, stop_at_lost: bool = False,
                    rule: GreedyRule | None = None) -> dict[str, Any]:
        """Greedy episodes of `params` by `rule` (default: the config's) from `poses` (the i-th,
        from 1, with noise seed noise_seed + i), summed up: mean of the mean |d|s, RMS,
        terminations, steps. stop_at_lost:
        the starts after the first episode that does not reach the path end are not flown (policy
        selection: such a network is not kept, by either keep rule, whatever the rest would say)."""
        results = []
        for i, pose in enumerate(poses, start=1):
            results.append(greedy_episode(self.bridge, self.agent, pose, noise_seed + i, self.config.episode, params,
                                          self._between_greedy_steps, rule))
            if stop_at_lost and results[-1]["termination"] != "path_end":
                break
        return {"mean_abs_d_m": round(float(np.mean([r["mean_abs_d_m"] for r in results])), 4),
                # episodes without ground truth (a real vehicle) have no RMS: leave them out, never count them as 0 m
                "rms_cross_track_m": _mean_or_blank([r["rms_cross_track_m"] for r in results]),
                "terminations": " ".join(r["termination"] for r in results),
                "steps": sum(r["steps"] for r in results),
                **{k: round(float(np.mean([r[k] for r in results])), 4)
                   for k in ("rudder_travel_deg_s", "rudder_reversals_per_min")}}

    def _between_greedy_steps(self) -> None:
        """Between greedy steps: keep the station link alive both ways (heartbeats; an evaluation
        lasts longer than the link timeout), refuse presses at once (nothing is learned), and
        give the evaluation up on a stop (the station's, or a signal's)."""
        station = self.station
        if station is not None:
            station.poll(0.0)
            for reward in station.pending:
                station.resolve(reward, feedback.REFUSED_NO_STEP, [])
            station.pending = []
            if station.stop_requested:
                self.stop_requested = True
        if self.stop_requested:
            raise EvaluationStopped

    def _policy_change(self) -> float | str:
        """policy_change of EVALS, and remember the network for the next evaluation."""
        agent, previous = self.agent, self.params_at_last_eval
        self.params_at_last_eval = copy_params(agent.params)
        probe = agent.replay.recent_states(10_000)[::5]
        if previous is None or not len(probe):
            return ""
        before = agent.q_values(probe, previous).argmax(axis=1)
        return round(float(np.mean(before != agent.q_values(probe).argmax(axis=1))), 4)

    def run_episode(self, episode: int) -> dict[str, Any] | None:
        cfg = self.config
        pose = start_pose(self.bridge.path, cfg.episode, self.start_rng)
        noise_seed = cfg.episode.seed * 100_003 + episode  # deterministic per episode (exact resume)
        obs = self.bridge.begin_episode(pose.north, pose.east, pose.heading, pose.speed, noise_seed)
        self.credit.clear()  # the clock jumps on reset: no credit across episodes
        epsilon = self.agent.epsilon_for_episode(episode - 1)
        self.agent.begin_episode(episode - 1)
        epoch_s = self.bridge.intake.epoch_ms / 1000.0  # the recording's sim_time is the vehicle clock
        self.recorder.set_time(epoch_s + obs.time_s, self.agent.steps, episode)
        self.recorder.log_event(f"episode {episode} starts, epsilon {epsilon:.2f}")
        stats, steps, reason, t0 = EpisodeStats(), 0, None, time.monotonic()
        track = [] if episode in cfg.episode.record_trajectories else None
        tid = -1  # the transition id of the last learning step
        while reason is None:
            if self.stop_requested:
                return None
            held = self._hold_while_paused(episode, steps, tid, obs, epsilon, stats)
            if held is not obs:  # a real-time pause: go on from where the safe controller left it
                obs = held
                reason = termination(obs.d, obs.finished, 0, cfg.episode, obs.breach)
                if reason is not None:
                    break
            action = self.agent.act(obs.state, epsilon)
            rudder = self.agent.rudder_angle_rad(action)
            rudder_before = self.bridge.rudder_rad
            next_obs = self.bridge.step(rudder)
            stats.rudder_commanded.append(self.bridge.rudder_rad)
            steps += 1
            reason = termination(next_obs.d, next_obs.finished, steps, cfg.episode, next_obs.breach)
            tid = self.agent.observe(obs.state, action, next_obs.reward, next_obs.state, reason in TERMINAL,
                                     rudder_change_rad=self.bridge.rudder_rad - rudder_before)
            self.longest_transition_s = max(self.longest_transition_s, next_obs.time_s - obs.time_s)
            if not self.credit.record_if_possible(tid, obs.time_s, next_obs.time_s):
                self.clock_anomalies += 1
                if self.clock_anomalies in (1, 10, 100, 1000):  # say so, without a line per step
                    log.warning("vehicle clock did not advance over step %d (%.3f -> %.3f s): no human "
                                "credit for it (%d such steps so far)", self.agent.steps, obs.time_s,
                                next_obs.time_s, self.clock_anomalies)
            if self.station is not None:
                self._talk_to_station(episode, steps, tid, obs, rudder, next_obs.reward, epsilon, stats)
            loss = self.agent.update_if_due()
            if loss is not None:
                stats.losses.append(loss)
            self.recorder.log_step(self.agent.steps, episode, epoch_s + next_obs.time_s, next_obs, rudder,
                                   next_obs.reward, epsilon, loss)
            stats.abs_d.append(abs(next_obs.d))
            stats.env_return += next_obs.reward
            if next_obs.truth_cross_track is not None:
                stats.truth_xte_sq.append(next_obs.truth_cross_track ** 2)
            if track is not None:
                track.append(_track_row(next_obs, rudder))
            obs = next_obs
        if reason == "geofence":
            self.bridge.stop_control(obs.breach or "geofence")
            self.recorder.log_event(f"geofence: {obs.breach or 'geofence'}, control handed back", "ERROR")
        if track is not None:
            _write_track(self.run_dir / "trajectories" / f"episode_{episode:04d}.csv", track)
        wall = time.monotonic() - t0
        return {
            "episode": episode, "steps": steps, "termination": reason,
            "mean_abs_d_m": round(float(np.mean(stats.abs_d)), 4),
            "rms_cross_track_m": round(math.sqrt(float(np.mean(stats.truth_xte_sq))), 4) if stats.truth_xte_sq else "",
            "env_return": round(stats.env_return, 4), "human_count": stats.human_count,
            "human_sum": round(stats.human_sum, 4), "epsilon": round(epsilon, 4),
            "mean_loss": round(float(np.mean(stats.losses)), 6) if stats.losses else "",
            **rudder_activity(stats.rudder_commanded, self.config.link.control_period_s),
            "wall_s": round(wall, 3), "steps_per_s": round(steps / wall, 1) if wall > 0 else 0.0,
        }

    def _publish_status(self, episode: int, step: int, tid: int, obs: Any, rudder: float, reward: float,
                        epsilon: float, stats: EpisodeStats) -> int:
        """The step's status to the station (auv_sil/feedback.py STATUS_FIELDS); its stamp, ms."""
        stamp_ms = self.bridge.intake.epoch_ms + round(obs.time_s * 1000)  # the vehicle's own clock
        (pn, pe), (sn, se) = obs.point, obs.target
        self.station.status(stamp_ms, {
            "EPISODE": episode, "STEP": step, "EPSILON": epsilon, "D": obs.d, "C": obs.course,
            "C_D": obs.desired_course, "CRS_ERR": obs.course_error, "RUDDER": rudder, "REWARD": reward,
            "LOSS": stats.losses[-1] if stats.losses else 0.0, "TID": tid,
            "PATH_CRS": math.atan2(se - pe, sn - pn), "LOS_M": math.hypot(sn - pn, se - pe)})
        return stamp_ms

    def _talk_to_station(self, episode: int, step: int, tid: int, obs: Any, rudder: float, reward: float,
                         epsilon: float, stats: EpisodeStats) -> None:
        """Publish the judged step, wait for its verdict in lockstep, credit what arrived."""
        station = self.station
        epoch_ms = self.bridge.intake.epoch_ms
        stamp_ms = self._publish_status(episode, step, tid, obs, rudder, reward, epsilon, stats)
        if self.bridge.lockstep and self.config.trainer.lockstep_sync and self.config.trainer.kind == "simulated":
            if not station.wait_verdict(stamp_ms, self.config.trainer.sync_timeout_s):
                self.verdicts_missed += 1
        else:
            station.poll(0.0)
        if station.save_requested:
            station.save_requested = False
            self.checkpoint()
        if station.stop_requested:
            self.stop_requested = True
        keep = []
        for reward_msg in station.pending:
            credit = self.credit.assign((reward_msg.stamp_ms - epoch_ms) / 1000.0)
            if credit.reason == "future":
                keep.append(reward_msg)
                continue
            code = {"too_old": feedback.REFUSED_TOO_OLD, "no_step": feedback.REFUSED_NO_STEP}.get(credit.reason)
            if code is not None:
                station.resolve(reward_msg, code, [], step, episode)
                self.recorder.log_event(f"human reward {reward_msg.value:+.1f} refused: {credit.reason}", "WARN",
                                        time_s=reward_msg.stamp_ms / 1000.0)
                continue
            apply_human_reward(self.agent.replay, credit, reward_msg.value)
            stats.human_count += 1
            stats.human_sum += reward_msg.value
            first_tid = credit.assignments[0][0]
            station.resolve(reward_msg, int(first_tid), list(credit.assignments), step, episode)
            self.recorder.log_human_reward(reward_msg.value, reward_msg.stamp_ms / 1000.0, step=step, episode=episode,
                                           position=(obs.estimate.north, obs.estimate.east),
                                           note=f"credited to transition {first_tid}")
        station.pending = keep

    def _hold_while_paused(self, episode: int, step: int, tid: int, obs: Any, epsilon: float,
                           stats: EpisodeStats) -> Any:
        """The station's pause: no learning, no stored transition, the step count stands still.

        Lockstep: no step is taken; the vehicle waits. Real time: the vehicle cannot wait, so the
        LOS+PID baseline holds the path, and its steps go to the station as status (the console
        keeps showing the vehicle). Presses meanwhile are refused: there is no step to credit.
        Returns the observation to go on from: the next stored transition starts there, not
        before the pause. A real-time hold also ends where the episode would (path end, corridor)."""
        station = self.station
        if station is None or not station.paused or self.stop_requested:
            return obs
        cfg = self.config
        hold = None if self.bridge.lockstep else LosPid(cfg.guidance.pid_kp, cfg.guidance.pid_ki, cfg.guidance.pid_kd,
                                                         math.radians(cfg.safety.max_rudder_deg))
        paused_at = obs.time_s
        station.set_state(feedback.PAUSED)
        how = "the vehicle waits (lockstep)" if hold is None else "LOS+PID holds the path"
        log.info("paused at episode %d step %d: no learning; %s", episode, step, how)
        self.recorder.log_event(f"paused at episode {episode} step {step}: {how}")
        try:
            while station.paused and not self.stop_requested:
                if hold is None:
                    station.poll(0.1)
                    self.bridge.link.poll(0.0)
                else:
                    rudder = hold(obs, cfg.link.control_period_s)
                    obs = self.bridge.step(rudder)
                    self._publish_status(episode, step, tid, obs, rudder, obs.reward, epsilon, stats)
                    station.poll(0.0)
                    if termination(obs.d, obs.finished, 0, cfg.episode, obs.breach) is not None:
                        break
                for reward in station.pending:  # nothing is being learned: say so at once
                    station.resolve(reward, feedback.REFUSED_NO_STEP, [])
                station.pending = []
                if station.stop_requested:
                    self.stop_requested = True
        finally:
            if not station.paused:  # (still paused at an episode's end: the next episode holds on)
                station.set_state(feedback.LEARNING)
        self.paused_s += obs.time_s - paused_at
        log.info("resumed at episode %d step %d after %.1f s of vehicle time", episode, step, obs.time_s - paused_at)
        self.recorder.log_event(f"resumed at episode {episode} step {step}")
        return obs

    def request_stop(self) -> None:
        self.stop_requested = True
        if self.station is not None:
            self.station.stop_requested = True  # do not wait for the station any longer

    def close(self) -> None:
        if self.station is not None:
            self.station.set_state(feedback.STOPPED)  # the console may quit now
        self.recorder.close()
        self.metrics_file.close()
        if self.station is not None:
            self.station.close()
        self.bridge.close()


def kept_rule(payload: dict[str, Any], agent: DQNAgent) -> GreedyRule:
    """The greedy rule a checkpoint's policy flies: the one its learner chose, else the config's."""
    chosen = payload["policy"]["greedy_rule"]
    return GreedyRule.parse(chosen) if chosen else agent.cfg.greedy_rule


def open_rows(path: Path, columns: list[str]) -> tuple[Any, csv.DictWriter]:
    """A CSV file to append rows to (line-buffered), its header written when new. A file written
    before a column was added keeps its own header: rows go in under it, the new columns left out."""
    header = columns
    if path.exists() and path.stat().st_size:
        with open(path, newline="") as f:
            header = next(csv.reader(f), columns)
    f = open(path, "a", newline="", buffering=1)
    writer = csv.DictWriter(f, header, extrasaction="ignore")
    if header is columns:
        writer.writeheader()
    return f, writer


def append_row(path: Path, columns: list[str], row: dict[str, Any]) -> None:
    f, writer = open_rows(path, columns)
    with f:
        writer.writerow(row)


def _mean_or_blank(values: list[float | None]) -> float | str:
    known = [v for v in values if v is not None]
    return round(float(np.mean(known)), 4) if known else ""


TRACK = ["time_s", "north", "east", "est_north", "est_east", "d", "rudder_rad"]


def _track_row(obs: Any, rudder: float) -> list[float]:
    truth = obs.truth
    tn, te = (truth.north, truth.east) if truth else (math.nan, math.nan)
    return [round(obs.time_s, 3), round(tn, 3), round(te, 3), round(obs.estimate.north, 3),
            round(obs.estimate.east, 3), round(obs.d, 3), round(rudder, 4)]


def _write_track(path: Path, rows: list[list[float]]) -> None:
    path.parent.mkdir(exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(TRACK)
        writer.writerows(rows)


def greedy_episode(bridge: Bridge, agent: DQNAgent, pose: Any, noise_seed: int, episode_cfg: Any,
                   params: Any = None, between_steps: Callable[[], None] | None = None,
                   rule: GreedyRule | None = None) -> dict[str, Any]:
    """One episode with the greedy policy of `params` (default: the agent's online network) by
    `rule` (default: the config's) and no learning; the evaluation metrics. `between_steps()`
    runs before every step."""
    rudder = (rule or agent.cfg.greedy_rule).pilot(lambda state: agent.q_values(state, params),
                                                   agent.cfg.rudder_actions_deg)

    def policy(obs: Any) -> float:
        if between_steps is not None:
            between_steps()
        return rudder(obs.state)
    return fly_episode(bridge, policy, pose, episode_cfg, noise_seed)


def evaluate(config: Any, checkpoint_path: Path, master: str | None, episodes: int, run_dir: Path) -> dict[str, Any]:
    """`learn --eval`: the checkpoint's policy (the kept one, else the newest network) flown
    greedily from the fixed evaluation starts, no learning, by the same code as `auv-sil fly`
    (inside the safety envelope unless envelope.enabled is false); `run_dir` gets config.yaml,
    episodes.csv, fly.tlog and, when recording is on, the recording."""
    from auv_sil.policy_file import Policy
    from autopilot_bridge.features import state_names
    from autopilot_bridge.fly import fly

    agent = new_agent(config)
    payload = checkpoints.read(checkpoint_path, agent)
    task, extended = config.path.task, config.guidance.extended_state
    policy = Policy(paired(payload["policy"]["network"]), agent.input_scale, tuple(config.agent.rudder_actions_deg),
                    task, extended, tuple(state_names(task, extended)), "",
                    {"source": str(checkpoint_path), "episode": payload["policy"]["episode"]},
                    kept_rule(payload, agent))
    recorder = Recorder.open(config.recording, recording_id_for(run_dir), "learner",
                             save_path=part_path(run_dir, "learner"), name=run_dir.name,
                             control_period_s=config.link.control_period_s)
    from autopilot_bridge.paths import make_path

    recorder.log_path(make_path(config.path))
    clock = {"offset_s": 0.0, "last_s": 0.0, "step": 0}

    def record(episode: int, step: int, obs: Any, rudder: float) -> None:
        # our simulator's reset restarts the vehicle clock: lay its episodes end to end (a real
        # vehicle's clock, the firmware's included, runs on through the drive back)
        if obs.time_s < clock["last_s"]:
            clock["offset_s"] += clock["last_s"]
        clock["step"] += 1
        clock["last_s"] = obs.time_s
        recorder.log_step(clock["step"], episode, clock["offset_s"] + obs.time_s, obs, rudder, obs.reward)

    def episode_end(row: dict[str, Any]) -> None:
        recorder.log_episode_end(row["episode"], row["mean_abs_d_m"], steps=row["steps"],
                                 termination=row["termination"], step=clock["step"],
                                 time_s=clock["offset_s"] + clock["last_s"],
                                 rudder_travel_deg_s=row["rudder_travel_deg_s"])

    try:
        summary = fly(config, policy, master, episodes, run_dir, command="learn --eval",
                      on_step=record if recorder.enabled else None,
                      on_episode=episode_end if recorder.enabled else None)
    finally:
        recorder.close()
    return {**summary, "checkpoint": str(checkpoint_path), "policy_episode": payload["policy"]["episode"]}


def install_signal_handlers(learner: Learner) -> None:
    def handler(signum: int, frame: Any) -> None:
        log.warning("signal %d: checkpointing and stopping", signum)
        learner.request_stop()

    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, handler)


__all__ = ["Learner", "evaluate", "run_name", "CheckpointError", "ConfigError", "install_signal_handlers"]
