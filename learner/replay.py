"""Experience replay with separate environment and human reward columns.

Human reward arrives late (the trainer reacts, the key press crosses the link), so it is not
frozen into a transition when the transition is stored: `add_human_reward` patches it in
afterwards, and `sample` sums the columns the agent learns from at sample time. The buffer also
remembers which transitions a verdict reached (`judged`): a step the trainer said nothing about
is not a verdict of 0, and `sample(judged_only=True)` draws only from the judged ones.

Every transition gets a `transition_id` that keeps increasing when the ring buffer wraps, so a
patch aimed at a transition that has since been overwritten is detected and refused.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

RewardSource = Literal["env", "human", "both"]


@dataclass(frozen=True)
class ReplayBatch:
    """A sampled minibatch, as numpy arrays with a leading batch axis."""

    states: np.ndarray  # (B, state_dim) float32
    actions: np.ndarray  # (B,) int64
    rewards: np.ndarray  # (B,) float32, from the requested reward source (n-step: discounted sum)
    next_states: np.ndarray  # (B, state_dim) float32, the state to bootstrap from
    dones: np.ndarray  # (B,) float32, 1.0 where the episode terminated (no bootstrap)
    transition_ids: np.ndarray  # (B,) int64, of the first transition of each row
    bootstrap_discounts: np.ndarray  # (B,) float32, gamma ** (transitions summed): weighs Q(next)


class ReplayBuffer:
    """A ring buffer of (state, action, env_reward, human_reward, next_state, done)."""

    def __init__(self, capacity: int, state_dim: int, seed: int | np.random.SeedSequence = 0):
        if capacity < 1 or state_dim < 1:
            raise ValueError(f"capacity and state_dim must be >= 1, got {capacity}, {state_dim}")
        self.capacity, self.state_dim = capacity, state_dim
        self.states = np.zeros((capacity, state_dim), dtype=np.float32)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.env_rewards = np.zeros(capacity, dtype=np.float32)
        self.human_rewards = np.zeros(capacity, dtype=np.float32)
        self.next_states = np.zeros((capacity, state_dim), dtype=np.float32)
        self.dones = np.zeros(capacity, dtype=np.float32)
        self.judged = np.zeros(capacity, dtype=bool)  # a human reward reached this transition
        # the transition starts where the one before it (id - 1) ended: n-step returns run on
        # through it (worked out once here, not per sampled row and step)
        self.follows = np.zeros(capacity, dtype=bool)
        self.next_id = 0  # id of the next transition added; slot = id % capacity
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return min(self.next_id, self.capacity)

    def add(self, state: Any, action: int, env_reward: float, next_state: Any, done: bool,
            human_reward: float = 0.0, judged: bool | None = None) -> int:
        """Store one transition; return its transition_id. `done` means terminated: a step cap
        (truncation) should pass done=False so the target still bootstraps. `judged`: whether a
        verdict reached it (None: whether human_reward is non-zero; a rudder cost in the human
        column is not a verdict)."""
        slot = self.next_id % self.capacity
        self.states[slot] = state
        self.actions[slot] = action
        self.env_rewards[slot] = env_reward
        self.human_rewards[slot] = human_reward
        self.next_states[slot] = next_state
        self.dones[slot] = float(done)
        self.judged[slot] = human_reward != 0.0 if judged is None else judged
        previous = (self.next_id - 1) % self.capacity
        self.follows[slot] = self.next_id > 0 and previous != slot and bool(
            np.all(self.states[slot] == self.next_states[previous]))
        transition_id = self.next_id
        self.next_id += 1
        return transition_id

    def contains(self, transition_id: int) -> bool:
        """True while the transition is stored (not yet overwritten)."""
        return self.next_id - self.capacity <= transition_id < self.next_id and transition_id >= 0

    def add_human_reward(self, transition_id: int, value: float) -> bool:
        """Add `value` to a stored transition's human reward; False if it is gone (or unknown)."""
        if not self.contains(transition_id):
            return False
        self.human_rewards[transition_id % self.capacity] += value
        self.judged[transition_id % self.capacity] = True
        return True

    def rewards_of(self, slots: np.ndarray, reward_source: RewardSource, human_weight: float = 1.0) -> np.ndarray:
        """The reward the agent learns from, for buffer slots, computed from the two columns
        (both: env + human_weight * human)."""
        if reward_source == "env":
            return self.env_rewards[slots]
        if reward_source == "human":
            return self.human_rewards[slots]
        if reward_source == "both":
            return self.env_rewards[slots] + np.float32(human_weight) * self.human_rewards[slots]
        raise ValueError(f"reward_source must be 'env', 'human' or 'both', got {reward_source!r}")

    def sample(self, batch_size: int, reward_source: RewardSource, human_weight: float = 1.0,
               n_step: int = 1, gamma: float = 0.0, judged_only: bool = False) -> ReplayBatch:
        """A uniform minibatch (with replacement) of stored transitions. With n_step > 1 each row
        is an n-step return from the sampled transition on: its reward and up to n - 1 following
        ones, discounted by gamma, summed at sample time (so late human reward counts), stopping
        early where the episode terminated, where the next stored transition does not start
        where this one ended (a new episode, a pause), or at the newest transition. judged_only:
        draw only transitions a human reward reached (all of them while none has)."""
        if len(self) == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        if n_step < 1:
            raise ValueError(f"n_step must be >= 1, got {n_step}")
        pool = np.flatnonzero(self.judged[:len(self)]) if judged_only else None
        if pool is not None and len(pool):
            slots = pool[self.rng.integers(0, len(pool), size=batch_size)]
        else:
            slots = self.rng.integers(0, len(self), size=batch_size)
        rewards = self.rewards_of(slots, reward_source, human_weight)
        # slot -> id: slots below the write position hold the newest lap of ids
        lap_start = self.next_id - self.next_id % self.capacity
        ids = np.where(slots < self.next_id % self.capacity, lap_start + slots, lap_start - self.capacity + slots)
        last, discounts = slots, np.full(batch_size, np.float32(gamma), dtype=np.float32)
        if n_step > 1:
            rewards, last, discounts = self._n_step_returns(ids, rewards, reward_source, human_weight, n_step, gamma)
        return ReplayBatch(self.states[slots], self.actions[slots], rewards, self.next_states[last],
                           self.dones[last], ids.astype(np.int64), discounts)

    def _n_step_returns(self, ids: np.ndarray, rewards: np.ndarray, reward_source: RewardSource,
                        human_weight: float, n_step: int, gamma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(discounted reward sums, slot of each row's last transition, gamma ** transitions)."""
        returns, last = rewards.copy(), ids % self.capacity
        discounts = np.full(len(ids), np.float32(gamma), dtype=np.float32)
        extends = self.dones[last] == 0
        for k in range(1, n_step):
            follower = ids + k
            extends &= follower < self.next_id
            follower_slot = follower % self.capacity
            extends &= self.follows[follower_slot]  # where extending, `last` is the follower's predecessor
            rows = np.flatnonzero(extends)
            returns[rows] += discounts[rows] * self.rewards_of(follower_slot[rows], reward_source, human_weight)
            discounts[rows] *= np.float32(gamma)
            last = np.where(extends, follower_slot, last)
            extends &= self.dones[follower_slot] == 0
        return returns, last, discounts

    def recent_states(self, count: int) -> np.ndarray:
        """The states of the last `count` transitions stored (fewer while the buffer holds
        fewer), oldest first (a copy)."""
        n = min(count, len(self))
        slots = (self.next_id - n + np.arange(n)) % self.capacity
        return self.states[slots]

    def state_dict(self) -> dict[str, Any]:
        """A copy of the stored rows, the id counter and the sampling RNG (exact resume)."""
        n = len(self)
        return {
            "capacity": self.capacity,
            "state_dim": self.state_dim,
            "next_id": self.next_id,
            "states": self.states[:n].copy(),
            "actions": self.actions[:n].copy(),
            "env_rewards": self.env_rewards[:n].copy(),
            "human_rewards": self.human_rewards[:n].copy(),
            "next_states": self.next_states[:n].copy(),
            "dones": self.dones[:n].copy(),
            "judged": self.judged[:n].copy(),
            "rng_state": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what `state_dict` returned (the buffer must have the same shape)."""
        if (state["capacity"], state["state_dim"]) != (self.capacity, self.state_dim):
            raise ValueError(
                f"replay shape mismatch: checkpoint capacity={state['capacity']} "
                f"state_dim={state['state_dim']}, buffer capacity={self.capacity} state_dim={self.state_dim}"
            )
        self.next_id = int(state["next_id"])
        n = len(self)
        for name in ("states", "actions", "env_rewards", "human_rewards", "next_states", "dones"):
            column = getattr(self, name)
            column[:] = 0
            column[:n] = np.asarray(state[name])
        # checkpoints from before the judged column: a verdict that summed to 0 is taken as none
        self.judged[:] = False
        self.judged[:n] = np.asarray(state["judged"]) if "judged" in state else self.human_rewards[:n] != 0
        # follows, from the rows themselves (the oldest row's predecessor is gone: never a follower)
        ids = self.next_id - n + np.arange(n)
        slots, previous = ids % self.capacity, (ids - 1) % self.capacity
        self.follows[:] = False
        self.follows[slots[1:]] = np.all(self.states[slots[1:]] == self.next_states[previous[1:]], axis=1)
        self.rng.bit_generator.state = state["rng_state"]
