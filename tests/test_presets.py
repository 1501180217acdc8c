"""Agent presets: `paper` is the paper's DQN over the paper's state, `improved` (the default) adds
the extended state, state normalisation, Polyak target updates and policy selection; an explicit
key always wins."""

from __future__ import annotations

import numpy as np
import pytest

from auv_sil.config import dump_config, load_config
from learner.training import new_agent

LINE = "configs/line.yaml"


def test_improved_is_the_default_and_sees_yaw_rate_and_rudder_scaled():
    config = load_config(LINE)
    agent = new_agent(config)
    assert config.agent.preset == "improved" and config.guidance.extended_state is True
    assert agent.state_dim == 4  # d, c, yaw rate, rudder
    cfg = agent.cfg
    assert (cfg.loss, cfg.double_dqn, cfg.target_tau, cfg.target_update_steps, cfg.normalise_state) == \
        ("huber", True, 0.01, 1, True)
    # the kept policy: of the networks that lost no selection start, the one that flew them best
    assert (cfg.policy_selection_starts, cfg.policy_selection_keep) == (4, "best")
    # 10 m off, 1 rad, 0.1 rad/s, 0.35 rad all reach the network as 1
    np.testing.assert_allclose(agent.network_input([10.0, 1.0, 0.1, 0.35]), [1, 1, 1, 1], rtol=1e-6)


def test_paper_preset_is_the_papers_dqn_over_the_papers_state():
    config = load_config(LINE, ["agent.preset=paper"])
    agent = new_agent(config)
    assert config.guidance.extended_state is False and agent.state_dim == 2  # {d, c}
    cfg = agent.cfg
    assert (cfg.loss, cfg.double_dqn, cfg.max_grad_norm, cfg.target_tau, cfg.target_update_steps) == \
        ("mse", False, 0.0, 1.0, 200)
    assert cfg.policy_selection_starts == 0  # the policy is the newest network
    assert agent.input_scale is None
    np.testing.assert_array_equal(agent.network_input([10.0, 1.0]), [10.0, 1.0])  # raw SI


def test_the_preset_sets_what_the_simulated_trainer_judges():
    """The paper's trainer judges the rudder's direction; improved's its size and its moves."""
    paper, improved = (load_config(LINE, [f"agent.preset={p}"]).trainer for p in ("paper", "improved"))
    assert (paper.oracle_rule, paper.steady_rudder) == ("direction", False)
    assert (improved.oracle_rule, improved.steady_rudder) == ("reference", True)
    explicit = load_config(LINE, ["trainer.oracle_rule=direction", "trainer.steady_rudder=false"]).trainer
    assert (explicit.oracle_rule, explicit.steady_rudder) == ("direction", False)


@pytest.mark.parametrize("preset", ["paper", "improved"])
def test_an_explicit_key_wins_over_the_preset(preset):
    config = load_config(LINE, [f"agent.preset={preset}", "guidance.extended_state=true",
                                "agent.target_tau=0.5", "agent.normalise_state=false"])
    agent = new_agent(config)
    assert agent.state_dim == 4 and agent.cfg.target_tau == 0.5 and agent.input_scale is None


def test_the_run_directory_config_keeps_the_state_it_was_trained_on(tmp_path):
    """config.yaml holds the resolved state, so a checkpoint's config still fits its network
    even if the preset's choice changes later."""
    dump_config(load_config(LINE), tmp_path / "config.yaml")
    reloaded = load_config(tmp_path / "config.yaml", ["agent.preset=paper"])
    assert reloaded.guidance.extended_state is True


def test_a_target_tau_outside_0_1_is_refused_naming_the_key():
    from auv_sil.config import ConfigError

    with pytest.raises(ConfigError, match=r"agent.target_tau: must be in \(0, 1\]"):
        load_config(LINE, ["agent.target_tau=0"])
