"""DQN agents of the paper: DQNE (environment reward), DQNH (human reward), DQNHE (both, summed).

One algorithm, read top to bottom: the Q-network (an MLP), acting (epsilon-greedy), the TD update
with a hard-copied target network, the episode-based epsilon schedule, and checkpoints that resume
bit-identically. The three agents differ only in which replay reward column they learn from
(`AgentConfig.kind`); `AgentConfig.preset` picks paper DQN or Double DQN + Huber + clipping.

The network lives in numpy (float32), forward, backward and Adam included. For a 2-64-64-7 MLP
and batches of 64, torch's per-operation dispatch costs more than the arithmetic: the same update
in numpy is ~4x faster (benchmarks/README.md, bench_training.py). The initial weights are
torch's nn.Linear init drawn in numpy (`initial_params`, bit for bit: a seed gives the same
network as a torch DQN would), and checkpoints are written by learner/torch_file.py, so that a
training learner never imports torch (~0.7 s of CPU per process). torch stays the oracle in
tests/test_dqn.py (the init, and the numpy update against its autograd + Adam);
`DQNAgent.q_network` exports the current weights as a torch module (learner/torch_network.py).

The caller (the training loop) owns the environment:

    agent = DQNAgent(config.agent, state_dim=2)
    agent.begin_episode(episode)            # at each episode's start: the Adam step's and rudder cost's schedules
    action = agent.act(state, agent.epsilon_for_episode(episode))
    ... send agent.rudder_angle_rad(action), wait for the next state and reward ...
    transition_id = agent.observe(state, action, env_reward, next_state, terminated)
    loss = agent.update_if_due()            # None until learning starts
    agent.replay.add_human_reward(transition_id, 0.8)   # whenever human reward arrives
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from auv_sil.lazy_import import lazy
from auv_sil.mlp import Params, forward, forward_keeping_inputs  # noqa: F401 (re-exported)
from learner import torch_file
from learner.replay import ReplayBuffer

torch = lazy("torch", globals(), "torch")  # for exports and reading torch files, never in training

if TYPE_CHECKING:  # only a type here; importing sections before auv_sil.config is circular
    from auv_sil.sections.agent import AgentConfig

CHECKPOINT_FORMAT = 2  # 2: numpy network and Adam state (1 held torch state_dicts)



def initial_params(seed: int, sizes: list[int]) -> Params:
    """The weights torch.manual_seed(seed) and then nn.Linear(sizes[i], sizes[i + 1]) for each layer
    draw, in numpy, bit for bit (tests/test_dqn.py compares them with torch's for several seeds
    and shapes). nn.Linear's init is kaiming_uniform_(a=sqrt(5)) on the weight, then U(-1/sqrt(fan_in),
    1/sqrt(fan_in)) on the bias; torch's uniform_ on the CPU takes one 32-bit word of its mt19937 per
    element, in order, keeps its low 24 bits as x in [0, 1) and returns from + x (to - from) in
    double, rounded to float32. Its mt19937 is seeded as std::mt19937 with the seed's low 32 bits,
    which is what numpy's legacy RandomState does with a 32-bit seed."""
    words = np.random.RandomState(seed & 0xFFFFFFFF)
    gain = math.sqrt(2.0 / (1 + math.sqrt(5) ** 2))  # torch.nn.init.calculate_gain("leaky_relu", sqrt(5))
    params = []
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
        drawn = []
        for shape, bound in (((fan_out, fan_in), math.sqrt(3.0) * (gain / math.sqrt(fan_in))),
                             ((fan_out,), 1.0 / math.sqrt(fan_in))):
            low, high = np.float32(-bound), np.float32(bound)
            raw = words.randint(0, 1 << 32, size=math.prod(shape), dtype=np.uint32)
            unit = (raw & np.uint32((1 << 24) - 1)).astype(np.float64) * 2.0 ** -24
            drawn.append((unit * np.float64(high - low) + np.float64(low)).astype(np.float32).reshape(shape))
        params.append((drawn[0].T.copy(), drawn[1]))  # torch's weight is (out, in); ours (in, out)
    return params


def copy_params(params: Params) -> Params:
    return [(W.copy(), b.copy()) for W, b in params]


def backward(params: Params, inputs: list[np.ndarray], grad_q: np.ndarray, out: Params) -> None:
    """d loss / d params into `out` (Params shaped like `params`), given d loss / d Q-values and
    forward_keeping_inputs' inputs."""
    grad = grad_q
    for layer in range(len(params) - 1, -1, -1):
        np.matmul(inputs[layer].T, grad, out=out[layer][0])
        grad.sum(axis=0, out=out[layer][1])
        if layer:  # through the ReLU: its output is the next layer's input
            grad = (grad @ params[layer][0].T) * (inputs[layer] > 0)


def flat_params(params: Params) -> tuple[np.ndarray, Params]:
    """One float32 vector holding all of `params` (copied), and Params that are views into it:
    Adam and the gradient clipping then cost a handful of numpy calls instead of a few per array
    (at these sizes a numpy call's overhead is most of its cost)."""
    flat = np.concatenate([p.ravel() for layer in params for p in layer]).astype(np.float32)
    views = views_of(flat, [p.shape for layer in params for p in layer])
    return flat, list(zip(views[0::2], views[1::2]))


def views_of(flat: np.ndarray, shapes: list[tuple[int, ...]]) -> list[np.ndarray]:
    """Consecutive views into a flat vector, one per shape, in order."""
    arrays, offset = [], 0
    for shape in shapes:
        size = math.prod(shape)
        arrays.append(flat[offset:offset + size].reshape(shape))
        offset += size
    return arrays


def _linear_schedule(start: float, end: float, episodes: int, episode: int) -> float:
    """start at episode 0, linearly to end at episode `episodes` and after (0 episodes: end)."""
    if episode < 0:
        raise ValueError(f"episode must be >= 0, got {episode}")
    if episodes == 0:
        return end
    return start + min(episode / episodes, 1.0) * (end - start)


class Adam:
    """torch.optim.Adam with its defaults (betas 0.9 / 0.999, eps 1e-8, no weight decay), its
    arithmetic in the same order, updating a flat parameter vector in place."""

    BETA1, BETA2, EPS = 0.9, 0.999, 1e-8

    def __init__(self, size: int, learning_rate: float):
        self.learning_rate = learning_rate
        self.step_count = 0
        self.first_moment = np.zeros(size, dtype=np.float32)
        self.second_moment = np.zeros(size, dtype=np.float32)
        self._scratch = (np.empty(size, dtype=np.float32), np.empty(size, dtype=np.float32))

    def step(self, flat: np.ndarray, flat_grad: np.ndarray) -> None:
        self.step_count += 1
        bias_correction1 = 1 - self.BETA1 ** self.step_count
        bias_correction2_sqrt = math.sqrt(1 - self.BETA2 ** self.step_count)
        step_size = self.learning_rate / bias_correction1
        m, v, g = self.first_moment, self.second_moment, flat_grad
        a, b = self._scratch
        m *= self.BETA1
        m += np.multiply(g, 1 - self.BETA1, out=a)
        v *= self.BETA2
        v += np.multiply(np.multiply(g, 1 - self.BETA2, out=a), g, out=a)
        denominator = np.add(np.divide(np.sqrt(v, out=a), bias_correction2_sqrt, out=a), self.EPS, out=a)
        flat -= np.divide(np.multiply(m, step_size, out=b), denominator, out=b)

    def state_dict(self, shapes: list[tuple[int, ...]]) -> dict[str, Any]:
        """The moments per parameter array (checkpoint format 2), in `shapes`."""
        return {"step_count": self.step_count,
                "first_moment": [m.copy() for m in views_of(self.first_moment, shapes)],
                "second_moment": [v.copy() for v in views_of(self.second_moment, shapes)]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.step_count = int(state["step_count"])
        for moment, stored in ((self.first_moment, state["first_moment"]), (self.second_moment, state["second_moment"])):
            moment[:] = np.concatenate([np.asarray(p, dtype=np.float32).ravel() for p in stored])


def clip_global_norm(grads: Params, flat_grad: np.ndarray, max_norm: float) -> None:
    """torch.nn.utils.clip_grad_norm_, in place: scale all gradients by min(1, max_norm / (norm +
    1e-6)). `grads` are views into `flat_grad`; the norm adds up per array, as torch does."""
    norm = math.sqrt(sum(float(np.dot(g.ravel(), g.ravel())) for layer in grads for g in layer))
    scale = min(1.0, max_norm / (norm + 1e-6))
    if scale < 1.0:
        flat_grad *= np.float32(scale)


class DQNAgent:
    """A DQN agent over `state_dim`-dimensional states and the config's rudder action set."""

    def __init__(self, cfg: AgentConfig, state_dim: int, state_scale: Any = None):
        """`state_scale`: the typical magnitude of each state component (the learner passes
        `features.state_scale`); with `cfg.normalise_state` the network sees state / state_scale.
        None: the state is taken as already scaled."""
        self.cfg = cfg = cfg.resolved()
        self.state_dim = state_dim
        self.input_scale: np.ndarray | None = None  # multiplies the state on its way into the network
        if cfg.normalise_state and state_scale is not None:
            if len(state_scale) != state_dim or not all(v > 0 for v in state_scale):
                raise ValueError(f"state_scale must be {state_dim} positive numbers, got {state_scale!r}")
            self.input_scale = (1.0 / np.asarray(state_scale, dtype=np.float32)).astype(np.float32)
        self.n_actions = len(cfg.rudder_actions_deg)
        self.reward_source = cfg.reward_source
        # only DQNH's reward is the verdicts alone; DQNHE's environment reward is on every step
        self.judged_only = bool(cfg.learn_from_judged_only) and self.reward_source == "human"

        # independent streams for exploration and replay sampling, all from one seed
        act_seed, replay_seed = np.random.SeedSequence(cfg.seed).spawn(2)
        self.rng = np.random.default_rng(act_seed)
        self.replay = ReplayBuffer(cfg.replay_capacity, state_dim, seed=replay_seed)

        self._set_params(initial_params(cfg.seed, [state_dim, *cfg.hidden_sizes, self.n_actions]))
        self.target_flat, self.target_params = flat_params(self.params)
        self.optimizer = Adam(self.flat.size, cfg.learning_rate)
        self._batch_offsets = np.arange(cfg.batch_size) * self.n_actions  # row starts in a flattened (batch, n_actions)

        self.steps = 0  # transitions observed
        self.rudder_change_cost = cfg.rudder_change_cost  # this episode's, per rad (begin_episode)
        self.updates = 0  # gradient steps taken
        self.last_q_mean: float | None = None  # mean Q(s, a) of the last batch, for charts

    def _set_params(self, params: Params) -> None:
        """Hold the online network in one flat vector (`flat`, with `params` its views) and a
        gradient buffer of the same layout (`flat_grad`, with `grads` its views)."""
        self.flat, self.params = flat_params(params)
        self.flat_grad, self.grads = flat_params(params)

    @property
    def q_network(self) -> Any:
        """The online network's current weights as a torch module (a copy: for export, tests)."""
        from learner.torch_network import module_of

        return module_of(self.params)

    @property
    def target_network(self) -> Any:
        """The target network's current weights as a torch module (a copy)."""
        from learner.torch_network import module_of

        return module_of(self.target_params)

    # ---- acting ---------------------------------------------------------------------------

    def network_input(self, states: Any) -> np.ndarray:
        """States (raw SI, as stored in replay) as the network sees them."""
        states = np.asarray(states, dtype=np.float32)
        return states if self.input_scale is None else states * self.input_scale

    def q_values(self, state: Any, params: Params | None = None) -> np.ndarray:
        """Q-values of one state (n_actions,) or a batch (n, n_actions): of the current weights,
        or of `params` (another network of this agent's shape, e.g. a kept policy)."""
        return forward(self.params if params is None else params, self.network_input(state))

    def greedy_action(self, state: Any, params: Params | None = None) -> int:
        """The action with the largest Q-value (evaluation), of the current weights or `params`."""
        return int(self.q_values(state, params).argmax())

    def act(self, state: Any, epsilon: float) -> int:
        """Epsilon-greedy: a uniformly random action with probability epsilon, else greedy."""
        if self.rng.random() < epsilon:
            return int(self.rng.integers(self.n_actions))
        return self.greedy_action(state)

    def rudder_angle_rad(self, action: int) -> float:
        """The rudder angle an action index stands for, rad."""
        if not 0 <= action < self.n_actions:
            raise IndexError(f"action must be in 0..{self.n_actions - 1}, got {action}")
        return math.radians(self.cfg.rudder_actions_deg[action])

    def epsilon_for_episode(self, episode: int) -> float:
        """Linear decay from epsilon_start (episode 0) to epsilon_end (episode >= decay)."""
        cfg = self.cfg
        return _linear_schedule(cfg.epsilon_start, cfg.epsilon_end, cfg.epsilon_decay_episodes, episode)

    def begin_episode(self, episode: int) -> None:
        """Set the Adam step and the rudder cost for training episode `episode` (from 0): each
        linear from its start (learning_rate, rudder_change_cost) to its end (learning_rate_end,
        rudder_change_cost_end) over its episodes, constant without an end. Worked out from the
        episode alone, so a resumed run steps exactly as an unbroken one."""
        cfg = self.cfg
        end = cfg.learning_rate if cfg.learning_rate_end is None else cfg.learning_rate_end
        self.optimizer.learning_rate = _linear_schedule(cfg.learning_rate, end, cfg.learning_rate_decay_episodes,
                                                        episode)
        end = cfg.rudder_change_cost if cfg.rudder_change_cost_end is None else cfg.rudder_change_cost_end
        self.rudder_change_cost = _linear_schedule(cfg.rudder_change_cost, end,
                                                   cfg.rudder_change_cost_ramp_episodes, episode)

    # ---- learning -------------------------------------------------------------------------

    def observe(self, state: Any, action: int, env_reward: float, next_state: Any, done: bool,
                human_reward: float = 0.0, rudder_change_rad: float = 0.0) -> int:
        """Store a transition and count the step; return its transition_id (for late human
        reward). `done` means terminated; pass False on a step-cap truncation. The rudder cost
        (this episode's rudder_change_cost x rudder_change_rad) goes, once, into the reward this kind learns
        from: the env column (DQNE, DQNHE), or the human column (DQNH), where it is no verdict."""
        self.steps += 1
        cost = self.rudder_change_cost * abs(rudder_change_rad)
        if cost and self.reward_source == "human":
            return self.replay.add(state, action, env_reward, next_state, done, human_reward - cost,
                                   judged=human_reward != 0.0)
        return self.replay.add(state, action, env_reward - cost, next_state, done, human_reward)

    def update_if_due(self) -> float | None:
        """`gradient_steps` x `update()` every `train_every` observed steps; call once per
        environment step. The last step's loss, or None when none was due or data is short."""
        if self.steps % self.cfg.train_every != 0:
            return None
        loss = None
        for _ in range(self.cfg.gradient_steps):
            loss = self.update()
        return loss

    def update(self) -> float | None:
        """One gradient step on a replay minibatch; the loss, or None while data is short."""
        cfg = self.cfg
        if len(self.replay) < max(cfg.learning_starts, cfg.batch_size):
            return None
        batch = self.replay.sample(cfg.batch_size, self.reward_source, cfg.human_reward_weight,
                                   cfg.n_step, cfg.gamma, judged_only=self.judged_only)

        states, next_states = self.network_input(batch.states), self.network_input(batch.next_states)
        taken = self._batch_offsets + batch.actions  # (row, action) in a flattened Q array
        next_q_target = forward(self.target_params, next_states)
        # one online pass over states and next states together would save a call but not keep
        # the bits: BLAS blocks a 128-row product differently from two 64-row ones (measured)
        if cfg.double_dqn:  # online network picks a', target network values it
            picked = self._batch_offsets + forward(self.params, next_states).argmax(axis=1)
            next_value = next_q_target.ravel()[picked]
        else:
            next_value = next_q_target.max(axis=1)
        td_target = batch.rewards + batch.bootstrap_discounts * next_value * (1.0 - batch.dones)

        q, inputs = forward_keeping_inputs(self.params, states)
        q_taken = q.ravel()[taken]
        error = q_taken - td_target
        grad_q = np.zeros_like(q)
        if cfg.loss == "mse":
            loss = float(np.mean(error * error))
            grad_q.ravel()[taken] = 2.0 * error / cfg.batch_size
        else:  # Huber with delta 1 (torch's smooth_l1_loss, beta 1)
            clipped = np.clip(error, -1.0, 1.0)
            # clipped * (error - clipped / 2): e^2 / 2 inside [-1, 1], |e| - 1/2 outside (exactly)
            loss = float(np.mean(clipped * (error - 0.5 * clipped)))
            grad_q.ravel()[taken] = clipped / cfg.batch_size

        backward(self.params, inputs, grad_q, out=self.grads)
        if cfg.max_grad_norm > 0:
            clip_global_norm(self.grads, self.flat_grad, cfg.max_grad_norm)
        self.optimizer.step(self.flat, self.flat_grad)
        self.updates += 1

        if self.updates % cfg.target_update_steps == 0:
            self._update_target()
        self.last_q_mean = float(q_taken.mean())
        return loss

    def _update_target(self) -> None:
        """target <- tau * online + (1 - tau) * target: a hard copy at tau 1 (bit-exact), Polyak
        averaging below."""
        tau = self.cfg.target_tau
        if tau >= 1.0:
            self.target_flat[:] = self.flat
            return
        # on the flat vectors: the same float32 arithmetic per element as per array, 2 numpy calls not 8
        self.target_flat *= np.float32(1.0 - tau)
        self.target_flat += np.float32(tau) * self.flat

    # ---- checkpoints ----------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """A snapshot (copied) of everything that decides future actions and losses."""
        return {
            "format": CHECKPOINT_FORMAT,
            "state_dim": self.state_dim,
            "n_actions": self.n_actions,
            "q_network": [p.copy() for layer in self.params for p in layer],
            "target_network": [p.copy() for layer in self.target_params for p in layer],
            "optimizer": self.optimizer.state_dict([p.shape for layer in self.params for p in layer]),
            "replay": self.replay.state_dict(),
            "rng_state": copy.deepcopy(self.rng.bit_generator.state),
            "steps": self.steps,
            "updates": self.updates,
            "last_q_mean": self.last_q_mean,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a `state_dict()` snapshot into an agent built with the same config."""
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"checkpoint format {state.get('format')!r} is not this version's "
                             f"({CHECKPOINT_FORMAT}); it was written by another auv-sil version")
        if (state["state_dim"], state["n_actions"]) != (self.state_dim, self.n_actions):
            raise ValueError(
                f"checkpoint is for state_dim={state['state_dim']} n_actions={state['n_actions']}, "
                f"this agent has state_dim={self.state_dim} n_actions={self.n_actions}"
            )
        shapes = [p.shape for layer in self.params for p in layer]
        stored = [tuple(p.shape) for p in state["q_network"]]
        if stored != shapes:
            raise ValueError(f"checkpoint network has layer shapes {stored}, this agent {shapes}")
        self._set_params(paired(state["q_network"]))
        self.target_flat, self.target_params = flat_params(paired(state["target_network"]))
        self.optimizer.load_state_dict(state["optimizer"])
        self.replay.load_state_dict(state["replay"])
        self.rng.bit_generator.state = copy.deepcopy(state["rng_state"])
        self.steps, self.updates = int(state["steps"]), int(state["updates"])
        self.last_q_mean = state["last_q_mean"]

    def save(self, path: str | Path) -> None:
        """Write a checkpoint that `torch.load(path)` reads with its safe default (weights_only)."""
        torch_file.save(self.state_dict(), path)

    def load(self, path: str | Path) -> None:
        """Restore a checkpoint written by `save`."""
        self.load_state_dict(as_arrays(torch.load(path, weights_only=True)))


def paired(flat: list[Any]) -> Params:
    """[W0, b0, W1, b1, ...] as float32 Params (copied)."""
    arrays = [np.array(p, dtype=np.float32) for p in flat]
    return list(zip(arrays[0::2], arrays[1::2]))


def as_tensors(value: Any) -> Any:
    """numpy arrays inside nested dicts/lists as torch tensors (torch.load's weights_only reads
    tensors, not numpy arrays)."""
    if isinstance(value, np.ndarray):
        return torch.from_numpy(value)
    if isinstance(value, dict):
        return {k: as_tensors(v) for k, v in value.items()}
    if isinstance(value, list):
        return [as_tensors(v) for v in value]
    return value


def as_arrays(value: Any) -> Any:
    """The inverse of as_tensors."""
    if isinstance(value, torch.Tensor):
        return value.numpy()
    if isinstance(value, dict):
        return {k: as_arrays(v) for k, v in value.items()}
    if isinstance(value, list):
        return [as_arrays(v) for v in value]
    return value
