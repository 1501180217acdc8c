"""DQN agent: learns tiny problems, presets, reward sources, determinism, exact resume, config."""

from __future__ import annotations

import copy
import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from auv_sil.config import ConfigError, load_config
from learner.dqn import DQNAgent, initial_params
from learner.torch_network import QNetwork, params_of

REPO = Path(__file__).resolve().parents[1]
LEFT, RIGHT = 0, 6  # -20 deg and +20 deg in the default action set


def agent_config(*overrides: str, **fields):
    """The agent section from the real loader (with --set style overrides), then field edits."""
    return dataclasses.replace(load_config(None, list(overrides)).agent, **fields)


# ---- learning -------------------------------------------------------------------------------


@pytest.mark.parametrize("preset", ["paper", "improved"])
def test_learns_a_contextual_bandit(preset):
    """Right rudder is rewarded when x > 0, left rudder when x < 0; one-step episodes."""
    agent = DQNAgent(agent_config(f"agent.preset={preset}", "agent.learning_starts=64"), state_dim=2)
    rng = np.random.default_rng(0)
    for _ in range(400):
        state = rng.uniform(-1, 1, size=2)
        action = agent.act(state, epsilon=1.0)
        correct = RIGHT if state[0] > 0 else LEFT
        agent.observe(state, action, 1.0 if action == correct else 0.0, state, True)
        agent.update_if_due()
    assert agent.updates == 400 - 64 + 1
    test_states = np.stack([np.linspace(-1, 1, 41), np.zeros(41)], axis=1)
    test_states = test_states[np.abs(test_states[:, 0]) > 0.1]
    greedy = [agent.greedy_action(s) for s in test_states]
    expected = [RIGHT if s[0] > 0 else LEFT for s in test_states]
    assert np.mean(np.array(greedy) == np.array(expected)) >= 0.95


@pytest.mark.parametrize("preset", ["paper", "improved"])
def test_learns_a_chain_by_bootstrapping(preset):
    """Six cells, reward only at the right end: needs the discounted target to spread back."""
    n_cells = 6
    target = ["agent.target_update_steps=25"] if preset == "paper" else []  # improved: Polyak every update
    cfg = agent_config(f"agent.preset={preset}", "agent.learning_starts=64", *target)
    agent = DQNAgent(cfg, state_dim=2)
    rng = np.random.default_rng(1)

    def features(cell: int) -> np.ndarray:
        return np.array([cell / (n_cells - 1), 1.0])

    for _ in range(600):
        cell = int(rng.integers(0, n_cells - 1))
        action = agent.act(features(cell), epsilon=1.0)
        next_cell = min(max(cell + int(np.sign(action - 3)), 0), n_cells - 1)
        done = next_cell == n_cells - 1
        agent.observe(features(cell), action, 1.0 if done else 0.0, features(next_cell), done)
        agent.update_if_due()
    for cell in range(n_cells - 1):
        assert agent.greedy_action(features(cell)) > 3, f"cell {cell}: {agent.q_values(features(cell))}"
    q_far, q_near = agent.q_values(features(0)).max(), agent.q_values(features(n_cells - 2)).max()
    assert q_far < q_near <= 1.2  # discounting: further from the goal is worth less


@pytest.mark.parametrize("kind,best", [("dqne", LEFT), ("dqnh", RIGHT), ("dqnhe", RIGHT)])
def test_reward_source_follows_the_kind(kind, best):
    """Env reward favours LEFT (+0.3), the trainer favours RIGHT (+1, others -1), given late."""
    agent = DQNAgent(agent_config(f"agent.kind={kind}", "agent.learning_starts=64"), state_dim=2)
    state = np.array([0.5, -0.5])
    for _ in range(300):
        action = agent.act(state, epsilon=1.0)
        transition_id = agent.observe(state, action, 0.3 if action == LEFT else 0.0, state, True)
        assert agent.replay.add_human_reward(transition_id, 1.0 if action == RIGHT else -1.0)
        agent.update()
    assert agent.greedy_action(state) == best


# ---- the update rule ------------------------------------------------------------------------


@pytest.mark.parametrize("preset", ["paper", "improved"])
def test_update_computes_the_preset_loss(preset):
    """One stored transition, target net frozen after one step: recompute the loss by hand."""
    cfg = agent_config(f"agent.preset={preset}", batch_size=1, replay_capacity=1, learning_starts=1,
                       target_update_steps=1000, learning_rate=0.05, gamma=0.9)
    agent = DQNAgent(cfg, state_dim=2)
    s, s2, action, reward = np.array([0.2, -0.4]), np.array([1.0, 0.5]), 2, 0.7
    agent.observe(s, action, reward, s2, False)
    agent.update()  # now the online and target networks differ
    st, st2 = torch.tensor(s[None], dtype=torch.float32), torch.tensor(s2[None], dtype=torch.float32)
    with torch.no_grad():
        q_taken = agent.q_network(st)[0, action]
        target_q = agent.target_network(st2)[0]
        if preset == "paper":
            expected = F.mse_loss(q_taken, reward + 0.9 * target_q.max())
        else:
            double = target_q[agent.q_network(st2)[0].argmax()]
            expected = F.smooth_l1_loss(q_taken, reward + 0.9 * double)
    assert agent.update() == pytest.approx(float(expected), rel=1e-5)


@pytest.mark.parametrize("preset", ["paper", "improved"])
def test_numpy_update_matches_torch_autograd_and_adam(preset):
    """The numpy forward/backward/clip/Adam against torch doing the same update on the same
    minibatches: losses and weights agree after 60 updates, target updates included (paper: hard
    copies every 20; improved: Polyak with tau 0.01 every update, and the state scaled)."""
    cfg = agent_config(f"agent.preset={preset}", learning_starts=32, batch_size=32,
                       target_update_steps=20 if preset == "paper" else 1,
                       max_grad_norm=0.5 if preset == "improved" else 0.0)  # small: clipping is active
    scale = np.array([10.0, 1.0, 0.1], dtype=np.float32)
    agent = DQNAgent(cfg, state_dim=3, state_scale=scale)
    online, target = agent.q_network, agent.target_network  # torch copies of the initial weights
    optimizer = torch.optim.Adam(online.parameters(), lr=agent.cfg.learning_rate)
    batches = []
    sample = agent.replay.sample
    agent.replay.sample = lambda *args, **kwargs: batches.append(sample(*args, **kwargs)) or batches[-1]
    rng = np.random.default_rng(3)
    for _ in range(32):
        agent.observe(rng.normal(size=3), int(rng.integers(7)), float(rng.normal()), rng.normal(size=3),
                      bool(rng.random() < 0.1))
    resolved = agent.cfg
    for update in range(1, 61):
        loss = agent.update()
        b = batches[-1]
        seen = scale if resolved.normalise_state else np.ones(3, dtype=np.float32)
        states, next_states = torch.from_numpy(b.states / seen), torch.from_numpy(b.next_states / seen)
        with torch.no_grad():
            next_q = target(next_states)
            if resolved.double_dqn:
                next_value = next_q.gather(1, online(next_states).argmax(1, keepdim=True)).squeeze(1)
            else:
                next_value = next_q.max(1).values
            y = torch.from_numpy(b.rewards) + resolved.gamma * next_value * (1 - torch.from_numpy(b.dones))
        q_taken = online(states).gather(1, torch.from_numpy(b.actions).unsqueeze(1)).squeeze(1)
        torch_loss = F.mse_loss(q_taken, y) if resolved.loss == "mse" else F.smooth_l1_loss(q_taken, y)
        optimizer.zero_grad()
        torch_loss.backward()
        if resolved.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(online.parameters(), resolved.max_grad_norm)
        optimizer.step()
        if update % resolved.target_update_steps == 0:
            with torch.no_grad():
                for t, o in zip(target.parameters(), online.parameters()):
                    t.mul_(1 - resolved.target_tau).add_(resolved.target_tau * o)
        assert loss == pytest.approx(float(torch_loss.detach()), rel=1e-4, abs=1e-6), f"update {update}"
    for ours, theirs in ((agent.q_network, online), (agent.target_network, target)):
        for a, b in zip(ours.parameters(), theirs.parameters()):
            np.testing.assert_allclose(a.detach().numpy(), b.detach().numpy(), rtol=1e-4, atol=1e-5)


def test_no_update_before_learning_starts_then_a_loss():
    agent = DQNAgent(agent_config(learning_starts=100, batch_size=32), state_dim=2)
    for k in range(99):
        agent.observe([k, 0], 0, 0.0, [k, 0], False)
        assert agent.update() is None
    agent.observe([0, 0], 0, 0.0, [0, 0], False)
    assert isinstance(agent.update(), float) and agent.updates == 1


def test_train_every_gates_update_if_due():
    agent = DQNAgent(agent_config(learning_starts=0, batch_size=1, train_every=3), state_dim=1)
    losses = []
    for _ in range(9):
        agent.observe([0.0], 0, 1.0, [0.0], True)
        losses.append(agent.update_if_due())
    assert [loss is not None for loss in losses] == [False, False, True] * 3
    assert agent.steps == 9 and agent.updates == 3


def test_gradient_steps_gives_that_many_updates_each_time_one_is_due():
    agent = DQNAgent(agent_config(learning_starts=0, batch_size=1, train_every=2, gradient_steps=3), state_dim=1)
    for _ in range(6):
        agent.observe([0.0], 0, 1.0, [0.0], True)
        agent.update_if_due()
    assert agent.steps == 6 and agent.updates == 9  # 3 due steps x 3 gradient steps


def test_target_network_is_a_hard_copy_every_target_update_steps_at_tau_1():
    agent = DQNAgent(agent_config(learning_starts=8, batch_size=8, target_update_steps=3, target_tau=1.0), state_dim=2)
    rng = np.random.default_rng(0)
    for _ in range(8):
        agent.observe(rng.normal(size=2), int(rng.integers(7)), float(rng.normal()), rng.normal(size=2), False)

    def same() -> bool:
        return all(torch.equal(a, b) for a, b in zip(agent.q_network.parameters(), agent.target_network.parameters()))

    assert same()
    agent.update(), agent.update()
    assert not same()
    agent.update()
    assert same()


def test_polyak_target_moves_a_tau_fraction_toward_the_online_network_each_update():
    agent = DQNAgent(agent_config(learning_starts=8, batch_size=8, target_update_steps=1, target_tau=0.25), state_dim=2)
    rng = np.random.default_rng(0)
    for _ in range(8):
        agent.observe(rng.normal(size=2), int(rng.integers(7)), float(rng.normal()), rng.normal(size=2), False)
    before = [p.detach().clone() for p in agent.target_network.parameters()]
    agent.update()
    for old, new, online in zip(before, agent.target_network.parameters(), agent.q_network.parameters()):
        torch.testing.assert_close(new, 0.75 * old + 0.25 * online)


# ---- acting ---------------------------------------------------------------------------------


def test_numpy_acting_matches_torch_and_follows_updates():
    agent = DQNAgent(agent_config(learning_starts=8, batch_size=8), state_dim=3)
    states = np.random.default_rng(0).normal(size=(20, 3)).astype(np.float32)
    for _ in range(2):
        with torch.no_grad():
            torch_q = agent.q_network(torch.from_numpy(states)).numpy()
        np.testing.assert_allclose(agent.q_values(states), torch_q, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(agent.q_values(states[0]), torch_q[0], rtol=1e-5, atol=1e-6)
        for s in states[:8]:
            agent.observe(s, 1, 1.0, s, True)
        agent.update()


def test_epsilon_greedy_extremes():
    agent = DQNAgent(agent_config(), state_dim=2)
    state = [0.1, 0.2]
    assert {agent.act(state, 0.0) for _ in range(20)} == {agent.greedy_action(state)}
    assert {agent.act(state, 1.0) for _ in range(300)} == set(range(7))


def test_epsilon_schedule_is_linear_in_episodes():
    agent = DQNAgent(agent_config(epsilon_start=1.0, epsilon_end=0.1, epsilon_decay_episodes=10), state_dim=2)
    assert agent.epsilon_for_episode(0) == 1.0
    assert agent.epsilon_for_episode(5) == pytest.approx(0.55)
    assert agent.epsilon_for_episode(10) == agent.epsilon_for_episode(500) == pytest.approx(0.1)
    flat = DQNAgent(agent_config(epsilon_decay_episodes=0, epsilon_end=0.02), state_dim=2)
    assert flat.epsilon_for_episode(0) == 0.02
    with pytest.raises(ValueError):
        agent.epsilon_for_episode(-1)


def test_adam_step_goes_linearly_to_its_end_over_the_decay_episodes():
    agent = DQNAgent(agent_config(learning_rate=1e-3, learning_rate_end=2.5e-4, learning_rate_decay_episodes=30),
                     state_dim=2)
    steps = []
    for episode in (0, 15, 30, 500):
        agent.begin_episode(episode)
        steps.append(agent.optimizer.learning_rate)
    assert steps == pytest.approx([1e-3, 6.25e-4, 2.5e-4, 2.5e-4])
    constant = DQNAgent(agent_config(learning_rate=5e-4), state_dim=2)
    constant.begin_episode(40)
    assert constant.optimizer.learning_rate == 5e-4  # no end: the step it started with


def test_rudder_angle_of_each_action():
    agent = DQNAgent(agent_config("agent.rudder_actions_deg=[-15, 0, 15]"), state_dim=2)
    assert agent.n_actions == 3
    assert [agent.rudder_angle_rad(a) for a in range(3)] == [math.radians(-15), 0.0, math.radians(15)]
    with pytest.raises(IndexError):
        agent.rudder_angle_rad(3)
    with pytest.raises(IndexError):
        agent.rudder_angle_rad(-1)


@pytest.mark.parametrize("seed", [0, 1, 123, 2**31 + 5, 2**32 + 7])
@pytest.mark.parametrize("sizes", [[2, 64, 64, 7], [4, 8, 16, 8, 5], [3, 1]])
def test_the_first_weights_are_torchs_nn_linear_init_drawn_in_numpy(seed, sizes):
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        torchs = params_of(QNetwork(sizes[0], sizes[-1], tuple(sizes[1:-1])))
    ours = initial_params(seed, sizes)
    assert len(ours) == len(torchs)
    for (w, b), (tw, tb) in zip(ours, torchs):
        assert w.dtype == b.dtype == np.float32
        assert np.array_equal(w, tw) and np.array_equal(b, tb)


def test_training_and_checkpointing_never_import_torch(tmp_path):
    """torch costs a learner process ~0.7 s of CPU to import: training and its checkpoints do
    without it (the weights' init and the checkpoint file are numpy's)."""
    script = ("import sys\n"
              "from auv_sil.config import load_config\n"
              "from learner.training import new_agent\n"
              "agent = new_agent(load_config('configs/line.yaml', []))\n"
              "agent.observe([0.1] * agent.state_dim, 1, -0.5, [0.2] * agent.state_dim, False)\n"
              f"agent.save({str(tmp_path / 'agent.pt')!r})\n"
              "print('torch' in sys.modules)\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "False"
    from learner.training import new_agent

    agent = new_agent(load_config(str(REPO / "configs" / "line.yaml"), []))
    agent.load(tmp_path / "agent.pt")  # torch.load reads what numpy wrote
    assert agent.steps == 1 and len(agent.replay) == 1


def test_network_shape_follows_hidden_sizes():
    net = QNetwork(4, 5, (8, 16, 8))
    shapes = [tuple(p.shape) for p in net.parameters()]
    assert shapes == [(8, 4), (8,), (16, 8), (16,), (8, 16), (8,), (5, 8), (5,)]


# ---- determinism and resume -----------------------------------------------------------------


def env_step(state: np.ndarray, action: int, k: int) -> tuple[np.ndarray, float, bool]:
    """A deterministic toy environment: the noise of step k is seeded by k alone."""
    noise = np.random.default_rng(k).normal(scale=0.1, size=2)
    next_state = np.clip(state + 0.1 * (action - 3) * np.array([1.0, -0.5]) + noise, -3, 3)
    reward = -abs(float(next_state[0])) + (0.5 if action == 3 else 0.0)
    return next_state, reward, bool(abs(next_state[0]) > 2.5)


def run(agent: DQNAgent, state: np.ndarray, first: int, last: int):
    """Steps first..last-1 with a per-step late human reward; the trace and the final state."""
    actions, losses = [], []
    for k in range(first, last):
        action = agent.act(state, epsilon=agent.epsilon_for_episode(k // 50))
        next_state, reward, done = env_step(state, action, k)
        transition_id = agent.observe(state, action, reward, next_state, done)
        if k % 3 == 0:
            agent.replay.add_human_reward(transition_id - 1, 0.5)
        actions.append(action)
        losses.append(agent.update_if_due())
        state = np.zeros(2) if done else next_state
    return actions, losses, state


RESUME_CFG = ("agent.kind=dqnhe", "agent.learning_starts=64", "agent.epsilon_decay_episodes=4",
              "agent.target_update_steps=40", "agent.replay_capacity=200")


def test_same_seed_same_actions_and_losses_other_seed_differs():
    trace_a = run(DQNAgent(agent_config(*RESUME_CFG, "agent.seed=7"), 2), np.zeros(2), 0, 250)
    trace_b = run(DQNAgent(agent_config(*RESUME_CFG, "agent.seed=7"), 2), np.zeros(2), 0, 250)
    trace_c = run(DQNAgent(agent_config(*RESUME_CFG, "agent.seed=8"), 2), np.zeros(2), 0, 250)
    assert trace_a[0] == trace_b[0] and trace_a[1] == trace_b[1]
    assert sum(loss is not None for loss in trace_a[1]) == 250 - 64 + 1
    assert trace_a[0] != trace_c[0]


@pytest.mark.parametrize("preset", ["paper", "improved"])
def test_resume_from_checkpoint_is_bit_identical(preset, tmp_path):
    cfg = agent_config(*RESUME_CFG, f"agent.preset={preset}")
    original = DQNAgent(cfg, 2)
    _, _, state = run(original, np.zeros(2), 0, 230)  # past the 200-transition wrap
    snapshot = original.state_dict()
    original.save(tmp_path / "agent.pt")
    actions, losses, _ = run(original, state, 230, 400)

    for restore in ("file", "state_dict"):
        resumed = DQNAgent(cfg, 2)
        if restore == "file":
            resumed.load(tmp_path / "agent.pt")
        else:
            resumed.load_state_dict(snapshot)  # the snapshot did not follow `original` on
        assert (resumed.steps, resumed.updates) == (230, 230 - 64 + 1)
        resumed_actions, resumed_losses, _ = run(resumed, state, 230, 400)
        assert resumed_actions == actions
        assert resumed_losses == losses  # exact floats, not approx
        for a, b in zip(original.q_network.parameters(), resumed.q_network.parameters()):
            assert torch.equal(a, b)


def test_checkpoint_of_another_shape_is_refused():
    agent = DQNAgent(agent_config(), 2)
    with pytest.raises(ValueError, match="state_dim"):
        DQNAgent(agent_config(), 4).load_state_dict(agent.state_dict())


def test_dqnh_learning_from_judged_steps_only_updates_on_them_and_dqnhe_on_every_step():
    def transitions_updated_on(kind):
        agent = DQNAgent(agent_config(f"agent.kind={kind}", "agent.learning_starts=32", "agent.batch_size=32",
                                      "agent.learn_from_judged_only=true"), state_dim=2)
        rng = np.random.default_rng(5)
        ids = [agent.observe(rng.normal(size=2), int(rng.integers(7)), 0.1, rng.normal(size=2), False)
               for _ in range(40)]
        for tid in ids[::4]:  # the trainer spoke on every fourth step
            agent.replay.add_human_reward(tid, 0.8)
        batches = []
        sample = agent.replay.sample
        agent.replay.sample = lambda *args, **kwargs: batches.append(sample(*args, **kwargs)) or batches[-1]
        for _ in range(20):
            agent.update()
        return set(np.concatenate([b.transition_ids for b in batches]).tolist()), set(ids[::4])

    updated, judged = transitions_updated_on("dqnh")
    assert updated == judged
    updated, judged = transitions_updated_on("dqnhe")  # its environment reward is on every step
    assert updated > judged


# ---- config ---------------------------------------------------------------------------------


def test_presets_resolve_and_explicit_values_win():
    paper = agent_config("agent.preset=paper").resolved()
    assert (paper.loss, paper.double_dqn, paper.max_grad_norm) == ("mse", False, 0.0)
    improved = agent_config("agent.preset=improved").resolved()
    assert (improved.loss, improved.double_dqn, improved.max_grad_norm) == ("huber", True, 10.0)
    mixed = agent_config("agent.preset=paper", "agent.loss=huber", "agent.max_grad_norm=5").resolved()
    assert (mixed.loss, mixed.double_dqn, mixed.max_grad_norm) == ("huber", False, 5.0)
    assert load_config().agent.loss is None  # unresolved in the loaded config: "from the preset"
    assert DQNAgent(agent_config("agent.preset=paper"), 2).cfg.loss == "mse"


def test_improved_preset_gives_each_agent_kind_its_measured_settings_and_explicit_values_win():
    """DQNHE three-step targets; both human-reward agents five episodes of exploration; DQNH a
    longer horizon on the judged steps alone, at half the Adam step, twice per update; DQNE a
    rudder cost of 2, DQNHE of 1 ramped to 2, DQNH none; hysteresis on the greedy choice for the
    two that learn from the trainer (0.25 DQNH, 0.15 DQNHE), DQNHE's greedy rudder low-passed and
    its rule chosen at the end from three more."""
    def per_kind(*overrides):
        agent = DQNAgent(agent_config(*overrides), 2)
        floor = next(ep for ep in range(100) if agent.epsilon_for_episode(ep) == agent.epsilon_for_episode(ep + 1))
        cfg = agent.cfg
        return (cfg.n_step, floor, cfg.gamma, cfg.learn_from_judged_only, agent.optimizer.learning_rate,
                cfg.gradient_steps, cfg.rudder_change_cost, cfg.rudder_change_cost_end, str(cfg.greedy_rule),
                len(cfg.greedy_rule_candidates))

    by_kind = {kind: per_kind(f"agent.kind={kind}") for kind in ("dqne", "dqnh", "dqnhe")}
    assert by_kind == {"dqne": (1, 20, 0.95, False, 1e-3, 1, 2.0, None, "argmax", 0),
                       "dqnh": (1, 5, 0.98, True, 5e-4, 2, 0.0, None, "hysteresis=0.25", 0),
                       "dqnhe": (3, 5, 0.95, False, 1e-3, 1, 1.0, 2.0, "hysteresis=0.15 lowpass=0.5", 3)}
    paper = (1, 20, 0.95, False, 1e-3, 1, 0.0, None, "argmax", 0)
    assert per_kind("agent.kind=dqnhe", "agent.preset=paper") == paper
    assert per_kind("agent.kind=dqnh", "agent.preset=paper") == paper
    # a blend asked for replaces the kind's hysteresis
    assert per_kind("agent.kind=dqnhe", "agent.greedy_temperature=0.2")[8] == "blend=0.2 lowpass=0.5"
    explicit = per_kind("agent.kind=dqnh", "agent.gamma=0.95", "agent.learn_from_judged_only=false",
                        "agent.epsilon_decay_episodes=20", "agent.learning_rate=0.001", "agent.gradient_steps=1",
                        "agent.rudder_change_cost=1.5", "agent.greedy_hysteresis=0")
    assert explicit == (1, 20, 0.95, False, 1e-3, 1, 1.5, None, "argmax", 0)  # explicit values win over the kind's preset


def test_defaults():
    cfg = load_config().agent
    assert cfg.rudder_actions_deg == (-20.0, -10.0, -5.0, 0.0, 5.0, 10.0, 20.0)
    assert (cfg.hidden_sizes, cfg.resolved().gamma, cfg.batch_size, cfg.train_every) == ((64, 64), 0.95, 64, 1)
    assert cfg.reward_source == "env"
    assert agent_config("agent.kind=dqnhe").reward_source == "both"


@pytest.mark.parametrize("override,key", [
    ("agent.gamma=1.5", "agent.gamma"),
    ("agent.gamma=1", "agent.gamma"),
    ("agent.rudder_actions_deg=[]", "agent.rudder_actions_deg"),
    ("agent.rudder_actions_deg=[0, 5, 5]", "agent.rudder_actions_deg"),
    ("agent.rudder_actions_deg=[0, 90]", "agent.rudder_actions_deg"),
    ("agent.batch_size=500000", "agent.batch_size"),
    ("agent.learning_starts=-1", "agent.learning_starts"),
    ("agent.epsilon_end=1.5", "agent.epsilon_end"),
    ("agent.hidden_sizes=[64, 0]", "agent.hidden_sizes"),
    ("agent.learning_rate=0", "agent.learning_rate"),
    ("agent.learning_rate_end=0", "agent.learning_rate_end"),
    ("agent.learning_rate_decay_episodes=-1", "agent.learning_rate_decay_episodes"),
    ("agent.rudder_change_cost_end=-1", "agent.rudder_change_cost_end"),
    ("agent.rudder_change_cost_ramp_episodes=-1", "agent.rudder_change_cost_ramp_episodes"),
    ("agent.train_every=0", "agent.train_every"),
    ("agent.target_update_steps=0", "agent.target_update_steps"),
    ("agent.max_grad_norm=-1", "agent.max_grad_norm"),
    ("agent.human_delay_window_s=[1.0, 0.5]", "agent.human_delay_window_s"),
    ("agent.human_delay_window_s=[0.5]", "agent.human_delay_window_s"),
    ("agent.human_credit_history_s=0.5", "agent.human_credit_history_s"),
    ("agent.kind=dqn", "agent.kind"),
    ("agent.loss=l1", "agent.loss"),
    ("agent.preset=fast", "agent.preset"),
    ("agent.seed=-3", "agent.seed"),
    ("agent.epsilon=0.1", "agent.epsilon"),
])
def test_impossible_values_name_the_key(override, key):
    with pytest.raises(ConfigError) as err:
        load_config(None, [override])
    assert err.value.key == key, str(err.value)


def test_dqnhe_with_human_reward_weight_0_updates_exactly_as_dqne():
    """The agent hands its human_reward_weight to replay: at 0 the human column drops out."""
    losses = {}
    for kind, weight in (("dqne", 1.0), ("dqnhe", 0.0), ("dqnhe", 1.0)):
        agent = DQNAgent(agent_config(f"agent.kind={kind}", f"agent.human_reward_weight={weight}",
                                      "agent.learning_starts=64", "agent.n_step=1"), state_dim=2)  # DQNHE's own is 3
        rng = np.random.default_rng(3)
        for _ in range(120):
            state = rng.uniform(-1, 1, size=2)
            transition_id = agent.observe(state, int(rng.integers(7)), float(state[0]), state, False)
            agent.replay.add_human_reward(transition_id, 0.8 if state[1] > 0 else -0.8)
            agent.update()
        losses[kind, weight] = [agent.update() for _ in range(5)]
    assert losses["dqnhe", 0.0] == losses["dqne", 1.0]
    assert losses["dqnhe", 1.0] != losses["dqne", 1.0]


def test_n_step_update_bootstraps_from_the_state_n_steps_on():
    """Two chained transitions, 2-step targets: the first is r0 + gamma r1 + gamma^2 max Q(s2),
    the newest (nothing follows yet) r1 + gamma max Q(s2); the loss is the mean over the rows sampled."""
    cfg = agent_config("agent.preset=paper", "agent.n_step=2", "agent.seed=1", batch_size=2,
                       replay_capacity=2, learning_starts=1, target_update_steps=1000, gamma=0.9)
    agent = DQNAgent(cfg, state_dim=2)
    s0, s1, s2 = np.array([0.2, -0.4]), np.array([1.0, 0.5]), np.array([-0.3, 0.8])
    agent.observe(s0, 2, 0.7, s1, False)
    agent.observe(s1, 4, -0.2, s2, False)
    with torch.no_grad():  # the target network is the initial online one (no copy before 1000)
        q_next = float(agent.q_network(torch.tensor(s2[None], dtype=torch.float32)).max())
        q = agent.q_network(torch.tensor(np.stack([s0, s1]), dtype=torch.float32))
    expected = {0: (float(q[0, 2]) - (0.7 + 0.9 * -0.2 + 0.81 * q_next)) ** 2,
                1: (float(q[1, 4]) - (-0.2 + 0.9 * q_next)) ** 2}
    slots = copy.deepcopy(agent.replay.rng).integers(0, 2, size=2)  # the rows update samples
    assert set(slots) == {0, 1}  # seed 1 samples both rows
    assert agent.update() == pytest.approx(np.mean([expected[int(k)] for k in slots]), rel=1e-5)


@pytest.mark.parametrize("kind", ["dqne", "dqnh", "dqnhe"])
def test_the_rudder_cost_goes_once_into_the_reward_each_kind_learns_from(kind):
    cfg = load_config(overrides=[f"agent.kind={kind}", "agent.rudder_change_cost=2.0"]).agent.resolved()
    agent = DQNAgent(cfg, state_dim=4)
    state = np.zeros(4, np.float32)
    tid = agent.observe(state, 3, 0.3, state, False, rudder_change_rad=-0.1)  # 0.1 rad moved: cost 0.2
    replay, slot = agent.replay, tid % agent.replay.capacity
    learned = float(replay.rewards_of(np.array([slot]), agent.reward_source)[0])
    expected = {"dqne": 0.3 - 0.2, "dqnh": -0.2, "dqnhe": 0.3 - 0.2}[kind]
    assert learned == pytest.approx(expected, abs=1e-6)
    assert not replay.judged[slot]  # a cost is no verdict: DQNH learning from judged steps skips it
    replay.add_human_reward(tid, 1.0)
    assert replay.judged[slot]
    assert float(replay.rewards_of(np.array([slot]), agent.reward_source)[0]) == pytest.approx(expected + (kind != "dqne"), abs=1e-6)


def test_a_ramped_rudder_cost_charges_each_transition_the_cost_of_its_episode():
    cfg = load_config(overrides=["agent.kind=dqne", "agent.rudder_change_cost=0", "agent.rudder_change_cost_end=2",
                                 "agent.rudder_change_cost_ramp_episodes=10"]).agent.resolved()
    agent = DQNAgent(cfg, state_dim=4)
    state, learned = np.zeros(4, np.float32), []
    for episode in (0, 5, 10, 25):
        agent.begin_episode(episode)
        tid = agent.observe(state, 3, 0.3, state, False, rudder_change_rad=0.1)
        learned.append(float(agent.replay.rewards_of(np.array([tid % agent.replay.capacity]), "env")[0]))
    # 0.1 rad moved at a cost of 0, 1, 2 and (the ramp over) 2 per rad
    assert learned == pytest.approx([0.3, 0.2, 0.1, 0.1], abs=1e-6)
