"""The `agent` section: the DQN agents (DQNE / DQNH / DQNHE), replay, exploration, human credit.

Some fields are set by a *preset* unless given explicitly: they default to None, meaning "from
the preset". `AgentConfig.resolved()` is the one place that fills them in; the agent only ever
reads a resolved config. The preset also picks the RL state (`guidance.extended_state`) and the
simulated trainer's rule (`trainer.oracle_rule`, `trainer.steady_rudder`), filled in by the config
loader, `auv_sil.config.load_config`.

    field                 paper        improved
    loss                  mse          huber (delta 1)
    double_dqn            false        true
    max_grad_norm         0 (off)      10
    target_tau            1 (copy)     0.01 (Polyak)
    target_update_steps   200          1
    normalise_state       false        true   (state / features.STATE_SCALE)
    policy_selection_starts 0          4      (the policy: a network that loses no start)
    policy_selection_keep newest       best   (of those, the lowest mean |d| from those starts)
    n_step                1            1      (one-step TD targets; DQNHE 3, KIND_PRESETS)
    epsilon_decay_episodes 20          20     (DQNH and DQNHE 5, KIND_PRESETS)
    gamma                 0.95         0.95   (DQNH 0.98, KIND_PRESETS)
    learning_rate         1e-3         1e-3   (DQNH 5e-4, KIND_PRESETS)
    learn_from_judged_only false       false  (DQNH true: minibatches of the steps judged)
    rudder_change_cost    0            2      (reward per rad of rudder moved; DQNH 0, DQNHE 1,
                                               KIND_PRESETS)
    rudder_change_cost_end -           -      (the cost ramped to over rudder_change_cost_ramp_
                                               episodes; DQNHE 2, KIND_PRESETS)
    greedy_hysteresis     0            0      (greedy flights keep the previous action when near;
                                               DQNH 0.25, DQNHE 0.15, KIND_PRESETS)
    greedy_temperature    0            0      (greedy flights blend the actions' angles; off)
    greedy_lowpass        1            1      (the greedy rudder low-passed; off; DQNHE 0.5)
    greedy_rule_candidates -           -      (the rules the learner may choose for its kept
                                               policy at the end; DQNHE's: hysteresis 0.25 or
                                               blend 0.15 or 0.2, low-passed, KIND_PRESETS)
    gradient_steps        1            1      (gradient steps per update due; DQNH 2, KIND_PRESETS)
    extended_state        false        true   (+ yaw rate, rudder angle)
    trainer.oracle_rule   direction    reference  (the simulated trainer's test of the rudder)
    trainer.steady_rudder false        true   (and a needless rudder move is wrong)

paper is Mnih et al. 2015 as the paper describes it, over the paper's state; improved is ours
(docs/results/README.md: what each change buys, measured on seeds 100-104).

An explicit value always wins over the preset, e.g. `--set agent.preset=paper --set
agent.loss=huber` is the paper's agent with a Huber loss.
"""

from dataclasses import dataclass, replace
from typing import Literal

from auv_sil.greedy import GreedyRule
from auv_sil.sections.validation import require

PRESETS: dict[str, dict[str, object]] = {
    "paper": {"loss": "mse", "double_dqn": False, "max_grad_norm": 0.0, "target_tau": 1.0,
              "target_update_steps": 200, "normalise_state": False, "policy_selection_starts": 0,
              "policy_selection_keep": "newest", "n_step": 1, "gradient_steps": 1,
              "epsilon_decay_episodes": 20, "gamma": 0.95, "learning_rate": 1e-3,
              "learn_from_judged_only": False, "rudder_change_cost": 0.0, "rudder_change_cost_end": None,
              "greedy_hysteresis": 0.0, "greedy_temperature": 0.0, "greedy_lowpass": 1.0,
              "greedy_rule_candidates": ()},
    "improved": {"loss": "huber", "double_dqn": True, "max_grad_norm": 10.0, "target_tau": 0.01,
                 "target_update_steps": 1, "normalise_state": True, "policy_selection_starts": 4,
                 "policy_selection_keep": "best", "n_step": 1, "gradient_steps": 1,
                 "epsilon_decay_episodes": 20, "gamma": 0.95, "learning_rate": 1e-3,
                 "learn_from_judged_only": False, "rudder_change_cost": 2.0, "rudder_change_cost_end": None,
                 "greedy_hysteresis": 0.0, "greedy_temperature": 0.0, "greedy_lowpass": 1.0,
                 "greedy_rule_candidates": ()},
}
"""Values of the preset-controlled agent fields, per preset."""

KIND_PRESETS: dict[str, dict[str, dict[str, object]]] = {
    "paper": {},
    "improved": {"dqnh": {"epsilon_decay_episodes": 5, "gamma": 0.98, "learn_from_judged_only": True,
                          "learning_rate": 5e-4, "gradient_steps": 2, "rudder_change_cost": 0.0,
                          "greedy_hysteresis": 0.25},
                 "dqnhe": {"n_step": 3, "epsilon_decay_episodes": 5, "rudder_change_cost": 1.0,
                           "rudder_change_cost_end": 2.0, "greedy_hysteresis": 0.15, "greedy_lowpass": 0.5,
                           "greedy_rule_candidates": ("hysteresis=0.25 lowpass=0.5", "blend=0.15 lowpass=0.5",
                                                      "blend=0.2 lowpass=0.5")}},
}
"""Per preset, values for one agent kind over PRESETS: where a change was measured to help one
agent and not another (n-step targets: DQNHE better on both tasks, DQNH worse). The agents that
learn from the trainer explore over 5 episodes, not 20: the trainer's verdicts steer them sooner
than random rudder does (DQNE keeps 20: within its bar, not tried with 5; docs/results). DQNH,
which has only the verdicts, looks further ahead (gamma 0.98, a ~5 s horizon: the verdict's sign
judges the rudder's direction, and what tells a close follower from a wide one is staying on the
path, which pays over the next seconds), learns from the steps the trainer judged alone, and
takes half the Adam step (the verdicts are a noisy target: with half the step its greedy
action changes on fewer states between evaluations) twice per step (two gradient steps per
update: what tells 5 deg of rudder from 20 in a bend is the trainer's thin closing signal, and
sinusoid DQNH was still learning it at the end of the budget; docs/results). With the improved
trainer (TRAINER_PRESETS: it judges the rudder's size and calls a needless move wrong) the agents
that learn from it fly with hysteresis on the greedy choice, DQNHE also with a rudder cost ramped
from 1 to 2 per rad over its first 10 episodes: on the tuning seeds a cost of 2 from the start
slowed DQNHE's convergence on the line past its bar, ramped in it did not, and with the margins
chosen there both agents fly within their travel goals at LOS+PID's tracking (docs/results,
"The rudder"). DQNHE's greedy rudder is also low-passed (half way to the new angle each step:
it alternates between neighbouring angles to hold one between them), and its learner chooses,
at the end, its kept policy's rule from these and its margin by the selection starts: some of
its policies swing the rudder between -5 and +5 deg about a straight path, which only blending
calms, while on the sinusoid blending weakens the rudder a bend needs (docs/results, "The greedy
rule"). Neither the low-pass nor a choice calmed DQNH on the tuning seeds, so it keeps its
margin."""

EXTENDED_STATE: dict[str, bool] = {"paper": False, "improved": True}
"""`guidance.extended_state` per preset, where the config leaves it unset."""

TRAINER_PRESETS: dict[str, dict[str, object]] = {
    "paper": {"oracle_rule": "direction", "steady_rudder": False},
    "improved": {"oracle_rule": "reference", "steady_rudder": True},
}
"""The simulated trainer's rule per preset, where the config leaves it unset: what the trainer is
asked to judge is part of the training protocol. The paper's trainer judges the rudder's
direction; improved's judges its size (near the LOS-P rudder) and calls a needless move wrong,
which is what calmed DQNH's and DQNHE's rudder (docs/results, "The rudder")."""

REWARD_SOURCES: dict[str, str] = {"dqne": "env", "dqnh": "human", "dqnhe": "both"}
"""Which replay reward column(s) each agent kind learns from (both: env + human, summed)."""


@dataclass(frozen=True)
class AgentConfig:
    """DQN with experience replay, a hard-copied target network and epsilon-greedy exploration.

    Defaults are tuned for ~100 episodes of ~1,000 steps at 10 Hz (docs/sources.md): learn from the
    first episode, one update per step, a small network and a fast episode-based epsilon decay.
    """

    kind: Literal["dqne", "dqnh", "dqnhe"] = "dqne"
    """Reward source: dqne environment reward, dqnh human reward, dqnhe both summed."""
    preset: Literal["paper", "improved"] = "improved"
    """Defaults of loss / double_dqn / max_grad_norm (see the module docstring)."""
    loss: Literal["mse", "huber"] | None = None
    """TD loss; None: from the preset. huber is smooth L1 with delta 1."""
    double_dqn: bool | None = None
    """Double DQN targets (online net picks a', target net values it); None: from the preset."""
    max_grad_norm: float | None = None
    """Clip the gradient's global L2 norm to this (0: no clipping); None: from the preset."""

    rudder_actions_deg: tuple[float, ...] = (-20.0, -10.0, -5.0, 0.0, 5.0, 10.0, 20.0)
    """The discrete action set: rudder angles, deg (positive turns to starboard)."""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the Q-network MLP (ReLU)."""
    learning_rate: float | None = None
    """Adam step size; None: from the preset (1e-3; improved DQNH 5e-4)."""
    learning_rate_end: float | None = None
    """The Adam step from episode learning_rate_decay_episodes on, reached linearly from
    learning_rate; None: learning_rate throughout. Tried for sinusoid DQNH (1e-3 to 2.5e-4 over 30
    episodes) and worse than a constant step on the tuning seeds (docs/results): an ablation knob."""
    learning_rate_decay_episodes: int = 30
    """Training episodes over which the Adam step goes from learning_rate to learning_rate_end."""
    gamma: float | None = None
    """Discount factor; None: from the preset (0.95: a ~2 s horizon at 10 Hz, as the calibration run
    of docs/sources.md used)."""
    batch_size: int = 64
    """Transitions per gradient step."""
    replay_capacity: int = 100_000
    """Replay buffer size, transitions (the oldest are overwritten)."""
    learning_starts: int = 200
    """No gradient step until the buffer holds this many transitions (and at least batch_size)."""
    train_every: int = 1
    """Updates are due every this many environment steps."""
    gradient_steps: int | None = None
    """Gradient steps each time an update is due, each on its own minibatch (SB3's
    `gradient_steps`): the replay ratio, gradient steps per environment step, is
    gradient_steps / train_every. None: from the preset (1; improved DQNH 2)."""
    target_update_steps: int | None = None
    """Update the target network every this many gradient steps; None: from the preset."""
    target_tau: float | None = None
    """Target update weight: target <- tau * online + (1 - tau) * target (1: a hard copy, as
    Mnih et al.; < 1: Polyak averaging, as SB3's `tau`); None: from the preset."""
    normalise_state: bool | None = None
    """Divide the state by typical magnitudes (`autopilot_bridge.features.STATE_SCALE`: d 10 m,
    angles 1 rad, yaw rate 0.1 rad/s, rudder 0.35 rad) before the network: raw SI, a yaw rate of
    0.09 rad/s sits next to a d of 15 m and barely moves the first layer. None: from the preset."""
    policy_selection_starts: int | None = None
    """learn: before each greedy evaluation, fly the newest network from this many other fixed
    starts (`episodes.selection_start_poses`: the ends of the training offset range, never the
    evaluation starts); a network that loses none of them becomes the kept policy, which the
    evaluation reports, `learn --eval` flies and the checkpoint's `policy` holds. Training goes on
    with the newest network either way, exactly as without selection. 0: the policy is always the
    newest network (the paper). None: from the preset (improved 4). Only with evaluations
    (episode.eval_every > 0): a run without them has no policy but the newest network."""
    policy_selection_keep: Literal["newest", "best"] | None = None
    """Which network that loses no selection start becomes the policy. newest: each one, as it
    passes. best: one that flies the selection starts with a mean |d| no higher than the kept
    policy's did (the kept one is never flown again: the starts and noise seeds are fixed, so it
    would fly them the same). None: from the preset (improved best)."""
    n_step: int | None = None
    """TD targets over this many transitions: r_t + gamma r_t+1 + ... + gamma^n max Q(s_t+n),
    summed at sample time from replay (learner/replay.py), cut short where an episode ends. A
    reward, the trainer's verdict above all, then reaches the state n steps before it in one
    update instead of n. None: from the preset."""
    epsilon_start: float = 1.0
    """Exploration rate in episode 0."""
    epsilon_end: float = 0.05
    """Exploration rate from episode `epsilon_decay_episodes` on."""
    epsilon_decay_episodes: int | None = None
    """Linear decay from start to end over this many episodes (0: epsilon_end throughout).
    Episode-based, not step-based: random rudder ends episodes early, so a step count would
    reach the floor late and unevenly (docs/sources.md). None: from the preset (20; improved
    DQNHE 5)."""
    seed: int = 0
    """Seed of network initialisation, exploration and replay sampling."""

    human_reward_weight: float = 1.0
    """DQNHE learns from env reward + this x human reward (1: the paper's plain sum). The
    environment reward is at most 0.4 per step; one verdict is worth several steps of it."""

    learn_from_judged_only: bool | None = None
    """DQNH: draw minibatches only from transitions a verdict reached. A step the trainer said
    nothing about is not a verdict of 0 (TAMER learns from the labelled steps alone); with the
    default trainer half the steps get none. DQNHE learns from every step (its environment reward
    is on all of them) and ignores this. None: from the preset (improved DQNH true)."""

    rudder_change_cost: float | None = None
    """The reward the agent learns from loses this much per rad the commanded rudder moved over
    the step (after the safety limits): r - cost |delta_t - delta_t-1|, in the env reward (DQNE,
    DQNHE) or the human one (DQNH; a step is still judged only if a verdict reached it). The
    paper's R says nothing of the rudder, and at 10 Hz neighbouring angles are near ties, so the
    greedy rudder flips every step; with the rudder in the state (extended_state) the agent can
    learn to hold it. The R reported (env_return, the figures) stays the paper's. None: from the
    preset."""
    rudder_change_cost_end: float | None = None
    """The rudder cost from episode rudder_change_cost_ramp_episodes on, reached linearly from
    rudder_change_cost (each transition keeps the cost of the episode it was flown in); None:
    from the preset, and where the preset has none, rudder_change_cost throughout (a constant
    cost: set it equal to rudder_change_cost). A cost from the first episode slows learning to track (the
    agent learns first to hold the rudder); ramped in, the agent tracks first and calms after."""
    rudder_change_cost_ramp_episodes: int = 10
    """Training episodes over which the rudder cost goes from rudder_change_cost to
    rudder_change_cost_end."""
    greedy_hysteresis: float | None = None
    """Greedy flights (evaluation, policy selection, learn --eval, fly, the Lua script) keep the
    previous action unless the greedy one beats it by more than this fraction of the Q spread
    (`auv_sil.greedy.sticky_choice`; 0: plain argmax). Training's own steps are unchanged.
    None: from the preset."""
    greedy_temperature: float | None = None
    """Greedy flights blend: the rudder is the actions' angles weighted by softmax(Q / (this x the
    Q spread)) (`auv_sil.greedy.blended_rudder_rad`; 0: one action's angle). Either this or
    greedy_hysteresis, not both. None: from the preset."""
    greedy_lowpass: float | None = None
    """The greedy rudder command moves this fraction of the way from the previous command to the
    angle chosen (a first-order low-pass filter in greedy flights; 1: off), in (0, 1]. None:
    from the preset."""
    greedy_rule_candidates: tuple[str, ...] | None = None
    """Greedy rules ('hysteresis=M', 'blend=T' or 'argmax', each optionally followed by
    ' lowpass=A'; auv_sil/greedy.py) the learner may fly
    its kept policy with instead of the one above: after the last episode it flies the kept network
    from the policy-selection starts by that rule and by each of these, and keeps the calmest
    (least rudder travel) of those that lose no start and track within greedy_rule_tolerance of
    the rule above; the final evaluation, checkpoint and exported policy fly it (the run's
    greedy_rules.csv lists what each flew). Needs policy selection. Empty: the rule above, always.
    None: from the preset."""
    greedy_rule_tolerance: float = 0.05
    """How much worse (a fraction of its mean |d| from the selection starts) a candidate greedy
    rule may track than the configured one and still be chosen."""

    human_credit: Literal["step", "window"] = "step"
    """How a late human reward stamped with vehicle time t_h is credited. step: all of it to the
    transition whose action was executing at t_h (right when the stamp names the judged moment,
    as the simulated trainer's does). window: spread over the transitions executing in
    [t_h - max, t_h - min] of human_delay_window_s, weighted by overlap (Deep TAMER)."""
    human_delay_window_s: tuple[float, float] = (0.2, 1.0)
    """(min, max) reaction delay, s, of a human pressing a key after the behaviour judged
    (window credit only; TAMER: mean ~0.56 s; Deep TAMER: Uniform[0.2, 4] s)."""
    human_credit_history_s: float = 10.0
    """How long step times are kept for crediting; older human rewards are refused as too old."""

    def __post_init__(self) -> None:
        actions = self.rudder_actions_deg
        require(len(actions) >= 1, "rudder_actions_deg", "must list at least one rudder angle")
        require(len(set(actions)) == len(actions), "rudder_actions_deg", f"has duplicates: {list(actions)}")
        require(all(abs(a) <= 45 for a in actions), "rudder_actions_deg", f"angles must be in [-45, 45] deg, got {list(actions)}")
        require(len(self.hidden_sizes) >= 1, "hidden_sizes", "must list at least one layer")
        require(all(h >= 1 for h in self.hidden_sizes), "hidden_sizes", f"widths must be >= 1, got {list(self.hidden_sizes)}")
        require(self.learning_rate is None or 0 < self.learning_rate <= 1, "learning_rate", f"must be in (0, 1], got {self.learning_rate}")
        require(self.learning_rate_end is None or 0 < self.learning_rate_end <= 1, "learning_rate_end",
                f"must be in (0, 1], got {self.learning_rate_end}")
        require(self.learning_rate_decay_episodes >= 0, "learning_rate_decay_episodes",
                f"must be >= 0, got {self.learning_rate_decay_episodes}")
        require(self.gamma is None or 0 <= self.gamma < 1, "gamma", f"must be in [0, 1), got {self.gamma}")
        require(self.batch_size >= 1, "batch_size", f"must be >= 1, got {self.batch_size}")
        require(self.replay_capacity >= 1, "replay_capacity", f"must be >= 1, got {self.replay_capacity}")
        require(self.batch_size <= self.replay_capacity, "batch_size",
                f"must be <= replay_capacity ({self.replay_capacity}), got {self.batch_size}")
        require(0 <= self.learning_starts <= self.replay_capacity, "learning_starts",
                f"must be in [0, replay_capacity], got {self.learning_starts}")
        require(self.human_reward_weight >= 0, "human_reward_weight", f"must be >= 0, got {self.human_reward_weight}")
        require(self.train_every >= 1, "train_every", f"must be >= 1, got {self.train_every}")
        require(self.gradient_steps is None or 1 <= self.gradient_steps <= 16, "gradient_steps",
                f"must be in [1, 16], got {self.gradient_steps}")
        require(self.target_update_steps is None or self.target_update_steps >= 1, "target_update_steps",
                f"must be >= 1, got {self.target_update_steps}")
        require(self.target_tau is None or 0 < self.target_tau <= 1, "target_tau",
                f"must be in (0, 1], got {self.target_tau}")
        for key in ("epsilon_start", "epsilon_end"):
            require(0 <= getattr(self, key) <= 1, key, f"must be in [0, 1], got {getattr(self, key)}")
        require(self.policy_selection_starts is None or 0 <= self.policy_selection_starts <= 16,
                "policy_selection_starts", "must be in [0, 16]")
        require(self.n_step is None or 1 <= self.n_step <= 50, "n_step", f"must be in [1, 50], got {self.n_step}")
        require(self.epsilon_decay_episodes is None or self.epsilon_decay_episodes >= 0,
                "epsilon_decay_episodes", f"must be >= 0, got {self.epsilon_decay_episodes}")
        require(0 <= self.seed < 2**32, "seed", f"must be in [0, 2^32), got {self.seed}")
        require(self.max_grad_norm is None or self.max_grad_norm >= 0, "max_grad_norm", "must be >= 0 (0: off)")
        require(self.rudder_change_cost is None or self.rudder_change_cost >= 0, "rudder_change_cost",
                f"must be >= 0, got {self.rudder_change_cost}")
        require(self.rudder_change_cost_end is None or self.rudder_change_cost_end >= 0, "rudder_change_cost_end",
                f"must be >= 0, got {self.rudder_change_cost_end}")
        require(self.rudder_change_cost_ramp_episodes >= 0, "rudder_change_cost_ramp_episodes",
                f"must be >= 0, got {self.rudder_change_cost_ramp_episodes}")
        require(self.greedy_hysteresis is None or 0 <= self.greedy_hysteresis < 1, "greedy_hysteresis",
                f"must be in [0, 1), got {self.greedy_hysteresis}")
        require(self.greedy_temperature is None or 0 <= self.greedy_temperature <= 1, "greedy_temperature",
                f"must be in [0, 1], got {self.greedy_temperature}")
        require(not (self.greedy_temperature and self.greedy_hysteresis), "greedy_temperature",
                "a greedy rule is hysteresis or blend, not both: set greedy_hysteresis or greedy_temperature to 0")
        require(self.greedy_lowpass is None or 0 < self.greedy_lowpass <= 1, "greedy_lowpass",
                f"must be in (0, 1], got {self.greedy_lowpass}")
        for text in self.greedy_rule_candidates or ():
            try:
                GreedyRule.parse(text)
            except ValueError as err:
                require(False, "greedy_rule_candidates", str(err))
        require(self.greedy_rule_tolerance >= 0, "greedy_rule_tolerance", f"must be >= 0, got {self.greedy_rule_tolerance}")
        window = self.human_delay_window_s
        require(len(window) == 2 and 0 <= window[0] <= window[1], "human_delay_window_s",
                f"must be [min, max] with 0 <= min <= max, got {list(window)}")
        require(self.human_credit_history_s > 0, "human_credit_history_s", "must be > 0")
        require(self.human_credit_history_s >= window[-1], "human_credit_history_s",
                "must be >= the max of human_delay_window_s")

    @property
    def greedy_rule(self) -> GreedyRule:
        """The greedy rule of greedy_hysteresis, greedy_temperature and greedy_lowpass (resolved config)."""
        return GreedyRule(hysteresis=self.greedy_hysteresis or 0.0, temperature=self.greedy_temperature or 0.0,
                          lowpass=1.0 if self.greedy_lowpass is None else self.greedy_lowpass)

    @property
    def reward_source(self) -> str:
        """Replay reward column(s) for this kind: 'env', 'human' or 'both'."""
        return REWARD_SOURCES[self.kind]

    def resolved(self) -> "AgentConfig":
        """This config with every preset-controlled field (None) filled in from `preset`."""
        preset = {**PRESETS[self.preset], **KIND_PRESETS[self.preset].get(self.kind, {})}
        filled = {key: value for key, value in preset.items() if getattr(self, key) is None}
        if self.greedy_temperature and self.greedy_hysteresis is None:
            filled["greedy_hysteresis"] = 0.0  # a blend asked for replaces the preset's hysteresis
        return replace(self, **filled)
