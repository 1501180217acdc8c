"""DQN agents of the paper: DQNE (environment reward), DQNH (human reward), DQNHE (both, summed).

One algorithm, read top to bottom: the Q-network, acting (epsilon-greedy, with a numpy copy of
the weights because a numpy forward of one state is ~7x faster than torch), the TD update with a
hard-copied target network, the episode-based epsilon schedule, and checkpoints that resume
bit-identically. The three agents differ only in which replay reward column they learn from
(`AgentConfig.kind`); `AgentConfig.preset` picks paper DQN or Double DQN + Huber + clipping.

The caller (the training loop) owns the environment:

    agent = DQNAgent(config.agent, state_dim=2)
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
import torch
import torch.nn as nn
import torch.nn.functional as F

from learner.replay import ReplayBuffer

if TYPE_CHECKING:  # only a type here; importing sections before auv_sil.config is circular
    from auv_sil.sections.agent import AgentConfig

CHECKPOINT_FORMAT = 1


class QNetwork(nn.Module):
    """MLP from a state to one Q-value per discrete rudder action."""

    def __init__(self, state_dim: int, n_actions: int, hidden_sizes: tuple[int, ...] = (64, 64)):
        super().__init__()
        layers: list[nn.Module] = []
        width = state_dim
        for hidden in hidden_sizes:
            layers += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        layers.append(nn.Linear(width, n_actions))
        self.network = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.network(x)


def numpy_weights(q_network: QNetwork) -> list[tuple[np.ndarray, np.ndarray]]:
    """(W, b) per linear layer, W as (in, out) so that a forward pass is x @ W + b."""
    linears = [m for m in q_network.network if isinstance(m, nn.Linear)]
    return [
        (m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy()) for m in linears
    ]


def numpy_forward(weights: list[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """The Q-network's forward pass in numpy (ReLU between layers)."""
    for W, b in weights[:-1]:
        x = np.maximum(x @ W + b, 0.0)
    W, b = weights[-1]
    return x @ W + b


class DQNAgent:
    """A DQN agent over `state_dim`-dimensional states and the config's rudder action set."""

    def __init__(self, cfg: AgentConfig, state_dim: int):
        torch.set_num_threads(1)  # one state per step, tiny batches: threads only add overhead
        self.cfg = cfg = cfg.resolved()
        self.state_dim = state_dim
        self.n_actions = len(cfg.rudder_actions_deg)
        self.reward_source = cfg.reward_source

        # independent streams for exploration and replay sampling, all from one seed
        act_seed, replay_seed = np.random.SeedSequence(cfg.seed).spawn(2)
        self.rng = np.random.default_rng(act_seed)
        self.replay = ReplayBuffer(cfg.replay_capacity, state_dim, seed=replay_seed)

        with torch.random.fork_rng(devices=[]):  # seed the init without touching global state
            torch.manual_seed(cfg.seed)
            self.q_network = QNetwork(state_dim, self.n_actions, cfg.hidden_sizes)
        self.target_network = QNetwork(state_dim, self.n_actions, cfg.hidden_sizes)
        self.target_network.load_state_dict(self.q_network.state_dict())
        self.optimizer = torch.optim.Adam(self.q_network.parameters(), lr=cfg.learning_rate)
        self._acting_weights = numpy_weights(self.q_network)

        self.steps = 0  # transitions observed
        self.updates = 0  # gradient steps taken
        self.last_q_mean: float | None = None  # mean Q(s, a) of the last batch, for charts

    # ---- acting ---------------------------------------------------------------------------

    def q_values(self, state: Any) -> np.ndarray:
        """Q-values of one state (n_actions,) or a batch (n, n_actions), current weights."""
        return numpy_forward(self._acting_weights, np.asarray(state, dtype=np.float32))

    def greedy_action(self, state: Any) -> int:
        """The action with the largest Q-value (evaluation)."""
        return int(self.q_values(state).argmax())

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
        if episode < 0:
            raise ValueError(f"episode must be >= 0, got {episode}")
        cfg = self.cfg
        if cfg.epsilon_decay_episodes == 0:
            return cfg.epsilon_end
        fraction = min(episode / cfg.epsilon_decay_episodes, 1.0)
        return cfg.epsilon_start + fraction * (cfg.epsilon_end - cfg.epsilon_start)

    # ---- learning -------------------------------------------------------------------------

    def observe(self, state: Any, action: int, env_reward: float, next_state: Any, done: bool,
                human_reward: float = 0.0) -> int:
        """Store a transition and count the step; return its transition_id (for late human
        reward). `done` means terminated; pass False on a step-cap truncation."""
        self.steps += 1
        return self.replay.add(state, action, env_reward, next_state, done, human_reward)

    def update_if_due(self) -> float | None:
        """`update()` every `train_every` observed steps; call once per environment step."""
        if self.steps % self.cfg.train_every != 0:
            return None
        return self.update()

    def update(self) -> float | None:
        """One gradient step on a replay minibatch; the loss, or None while data is short."""
        cfg = self.cfg
        if len(self.replay) < max(cfg.learning_starts, cfg.batch_size):
            return None
        batch = self.replay.sample(cfg.batch_size, self.reward_source)
        states = torch.from_numpy(batch.states)
        actions = torch.from_numpy(batch.actions)
        rewards = torch.from_numpy(batch.rewards)
        next_states = torch.from_numpy(batch.next_states)
        dones = torch.from_numpy(batch.dones)

        with torch.no_grad():
            next_q_target = self.target_network(next_states)
            if cfg.double_dqn:  # online network picks a', target network values it
                next_actions = self.q_network(next_states).argmax(dim=1, keepdim=True)
                next_value = next_q_target.gather(1, next_actions).squeeze(1)
            else:
                next_value = next_q_target.max(dim=1).values
            td_target = rewards + cfg.gamma * next_value * (1.0 - dones)

        q_taken = self.q_network(states).gather(1, actions.unsqueeze(1)).squeeze(1)
        if cfg.loss == "mse":
            loss = F.mse_loss(q_taken, td_target)
        else:
            loss = F.smooth_l1_loss(q_taken, td_target)

        self.optimizer.zero_grad()
        loss.backward()
        if cfg.max_grad_norm > 0:
            nn.utils.clip_grad_norm_(self.q_network.parameters(), cfg.max_grad_norm)
        self.optimizer.step()
        self.updates += 1

        if self.updates % cfg.target_update_steps == 0:
            self.target_network.load_state_dict(self.q_network.state_dict())
        self._acting_weights = numpy_weights(self.q_network)
        self.last_q_mean = float(q_taken.detach().mean())
        return float(loss.detach())

    # ---- checkpoints ----------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """A snapshot (copied) of everything that decides future actions and losses."""
        return copy.deepcopy({
            "format": CHECKPOINT_FORMAT,
            "state_dim": self.state_dim,
            "n_actions": self.n_actions,
            "q_network": self.q_network.state_dict(),
            "target_network": self.target_network.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "replay": self.replay.state_dict(),
            "rng_state": self.rng.bit_generator.state,
            "torch_rng_state": torch.get_rng_state(),
            "steps": self.steps,
            "updates": self.updates,
            "last_q_mean": self.last_q_mean,
        })

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a `state_dict()` snapshot into an agent built with the same config."""
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"unknown checkpoint format {state.get('format')!r}")
        if (state["state_dim"], state["n_actions"]) != (self.state_dim, self.n_actions):
            raise ValueError(
                f"checkpoint is for state_dim={state['state_dim']} n_actions={state['n_actions']}, "
                f"this agent has state_dim={self.state_dim} n_actions={self.n_actions}"
            )
        self.q_network.load_state_dict(state["q_network"])
        self.target_network.load_state_dict(state["target_network"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.replay.load_state_dict(state["replay"])
        self.rng.bit_generator.state = state["rng_state"]
        torch.set_rng_state(state["torch_rng_state"])
        self.steps, self.updates = int(state["steps"]), int(state["updates"])
        self.last_q_mean = state["last_q_mean"]
        self._acting_weights = numpy_weights(self.q_network)

    def save(self, path: str | Path) -> None:
        """Write a checkpoint that `torch.load(path)` reads with its safe default (weights_only)."""
        state = self.state_dict()
        state["replay"] = {
            k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in state["replay"].items()
        }
        torch.save(state, path)

    def load(self, path: str | Path) -> None:
        """Restore a checkpoint written by `save`."""
        self.load_state_dict(torch.load(path, weights_only=True))
