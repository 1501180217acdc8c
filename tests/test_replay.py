"""Replay buffer (ids, wrap-around, late human reward, reward sources, resume) and human credit."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from learner.credit import Credit, HumanCredit, apply_human_reward
from learner.replay import ReplayBuffer


def fill(buffer: ReplayBuffer, n: int) -> list[int]:
    """Add n transitions whose state encodes their index and env reward is index / 100."""
    return [buffer.add([i, -i], i % 7, i / 100, [i + 1, -i - 1], i % 5 == 4) for i in range(n)]


# ---- replay ---------------------------------------------------------------------------------


def test_ids_increase_through_wrap_and_len_is_capped():
    buffer = ReplayBuffer(capacity=4, state_dim=2, seed=0)
    assert len(buffer) == 0
    assert fill(buffer, 10) == list(range(10))
    assert len(buffer) == 4
    assert [buffer.contains(i) for i in range(11)] == [False] * 6 + [True] * 4 + [False]


def test_recent_states_are_the_last_stored_oldest_first_across_the_wrap():
    buffer = ReplayBuffer(capacity=4, state_dim=2, seed=0)
    fill(buffer, 2)
    assert buffer.recent_states(10)[:, 0].tolist() == [0, 1]  # fewer stored than asked
    fill(buffer, 7)  # ids 0..6 after the first two: the ring has wrapped
    assert buffer.recent_states(3)[:, 0].tolist() == [4, 5, 6]


def test_sampled_rows_match_their_ids_after_wrap():
    buffer = ReplayBuffer(capacity=5, state_dim=2, seed=1)
    fill(buffer, 13)
    batch = buffer.sample(200, "env")
    assert set(batch.transition_ids) == {8, 9, 10, 11, 12}
    np.testing.assert_array_equal(batch.states[:, 0], batch.transition_ids)
    np.testing.assert_array_equal(batch.next_states[:, 0], batch.transition_ids + 1)
    np.testing.assert_array_equal(batch.actions, batch.transition_ids % 7)
    np.testing.assert_allclose(batch.rewards, batch.transition_ids / 100, rtol=1e-6)
    np.testing.assert_array_equal(batch.dones, (batch.transition_ids % 5 == 4).astype(np.float32))
    assert batch.states.dtype == np.float32 and batch.actions.dtype == np.int64


def test_late_human_reward_changes_human_and_both_not_env():
    buffer = ReplayBuffer(capacity=8, state_dim=2, seed=2)
    fill(buffer, 8)
    assert buffer.add_human_reward(3, 0.8)
    assert buffer.add_human_reward(3, -0.5)  # patches add up
    by_source = {}
    for source in ("env", "human", "both"):
        batch = buffer.sample(400, source)
        by_source[source] = dict(zip(batch.transition_ids.tolist(), batch.rewards.tolist()))
    assert by_source["env"][3] == pytest.approx(0.03)
    assert by_source["human"][3] == pytest.approx(0.3)
    assert by_source["both"][3] == pytest.approx(0.33)
    for tid in set(by_source["human"]) - {3}:
        assert by_source["human"][tid] == 0.0
        assert by_source["both"][tid] == pytest.approx(by_source["env"][tid])


def test_human_reward_at_add_time():
    buffer = ReplayBuffer(capacity=2, state_dim=1, seed=0)
    buffer.add([0.0], 0, 1.0, [1.0], False, human_reward=-0.8)
    assert buffer.sample(1, "both").rewards[0] == pytest.approx(0.2)


def test_patch_to_overwritten_or_unknown_transition_is_refused():
    buffer = ReplayBuffer(capacity=3, state_dim=2, seed=0)
    fill(buffer, 5)  # ids 2, 3, 4 remain
    before = buffer.human_rewards.copy()
    assert not buffer.add_human_reward(1, 0.8)  # overwritten by id 4 (same slot)
    assert not buffer.add_human_reward(5, 0.8)  # not added yet
    assert not buffer.add_human_reward(-1, 0.8)
    np.testing.assert_array_equal(buffer.human_rewards, before)
    assert buffer.add_human_reward(2, 0.8)


def test_unknown_reward_source_and_empty_buffer_are_errors():
    buffer = ReplayBuffer(capacity=3, state_dim=2, seed=0)
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(1, "env")
    fill(buffer, 2)
    with pytest.raises(ValueError, match="reward_source"):
        buffer.sample(1, "human+env")  # type: ignore[arg-type]


def test_state_dict_resumes_samples_exactly():
    a = ReplayBuffer(capacity=6, state_dim=2, seed=3)
    fill(a, 9)
    a.add_human_reward(7, 0.5)
    a.sample(10, "both")
    b = ReplayBuffer(capacity=6, state_dim=2, seed=99)
    b.load_state_dict(a.state_dict())
    for _ in range(3):
        x, y = a.sample(16, "both"), b.sample(16, "both")
        np.testing.assert_array_equal(x.transition_ids, y.transition_ids)
        np.testing.assert_array_equal(x.rewards, y.rewards)
    assert a.add([0, 0], 0, 0.0, [0, 0], False) == b.add([0, 0], 0, 0.0, [0, 0], False) == 9
    with pytest.raises(ValueError, match="shape mismatch"):
        ReplayBuffer(capacity=5, state_dim=2).load_state_dict(a.state_dict())


def test_judged_only_draws_just_the_transitions_a_verdict_reached_and_survives_a_resume():
    buffer = ReplayBuffer(capacity=8, state_dim=2, seed=4)
    fill(buffer, 6)
    assert set(buffer.sample(200, "human", judged_only=True).transition_ids) == set(range(6))  # none judged yet: all
    buffer.add_human_reward(2, 0.8)
    buffer.add_human_reward(4, -0.5)
    buffer.add_human_reward(5, 0.5)
    buffer.add_human_reward(5, -0.5)  # two verdicts that cancel are still verdicts
    buffer.add([9, 9], 0, 0.0, [9, 9], False, human_reward=-0.8)  # id 6, judged when stored
    batch = buffer.sample(400, "human", judged_only=True)
    assert set(batch.transition_ids) == {2, 4, 5, 6}
    assert set(buffer.sample(400, "human").transition_ids) == set(range(7))  # off: every transition
    resumed = ReplayBuffer(capacity=8, state_dim=2, seed=99)
    resumed.load_state_dict(buffer.state_dict())
    assert set(resumed.sample(400, "human", judged_only=True).transition_ids) == {2, 4, 5, 6}
    old = {k: v for k, v in buffer.state_dict().items() if k != "judged"}  # a checkpoint from before
    resumed.load_state_dict(old)
    assert set(resumed.sample(400, "human", judged_only=True).transition_ids) == {2, 4, 6}


@settings(max_examples=60, deadline=None)
@given(capacity=st.integers(1, 9), n=st.integers(1, 40), patch=st.integers(-3, 45))
def test_patch_accepted_exactly_for_the_last_capacity_ids(capacity, n, patch):
    buffer = ReplayBuffer(capacity=capacity, state_dim=2, seed=0)
    fill(buffer, n)
    stored = max(0, n - capacity) <= patch < n
    assert buffer.add_human_reward(patch, 1.0) is stored
    batch = buffer.sample(64, "human")
    assert set(batch.transition_ids.tolist()) <= set(range(max(0, n - capacity), n))
    np.testing.assert_array_equal(batch.rewards, (batch.transition_ids == patch).astype(np.float32))


# ---- human credit ---------------------------------------------------------------------------


def steps_at_10hz(credit: HumanCredit, n: int, t0: float = 100.0, first_id: int = 0) -> None:
    for k in range(n):
        credit.record(first_id + k, t0 + 0.1 * k, t0 + 0.1 * (k + 1))


def test_step_credit_goes_to_the_action_executing_at_the_stamp():
    credit = HumanCredit("step")
    steps_at_10hz(credit, 20)  # transition k runs over [100 + 0.1 k, 100 + 0.1 (k + 1))
    assert credit.assign(100.55) == Credit(((5, 1.0),))
    assert credit.assign(100.0) == Credit(((0, 1.0),))
    assert credit.assign(101.0).assignments == ((10, 1.0),)  # a boundary belongs to the next step


def test_step_credit_reasons():
    credit = HumanCredit("step", history_s=1.0)
    assert credit.assign(5.0).reason == "future"  # nothing recorded yet
    steps_at_10hz(credit, 30)  # 100.0 .. 103.0; keeps ~1 s
    assert credit.assign(103.0).reason == "future"  # the next action is still running
    assert credit.assign(101.5).reason == "too_old"
    assert len(credit.spans) <= 12
    credit.record(99, 103.5, 103.6)  # a gap: 103.0 .. 103.5 (e.g. an episode reset)
    assert credit.assign(103.2).reason == "no_step"
    assert credit.assign(103.55).assignments == ((99, 1.0),)
    assert not credit.assign(103.2).credited and credit.assign(103.55).credited


def test_window_credit_spreads_by_overlap_and_sums_to_one():
    credit = HumanCredit("window", delay_window_s=(0.2, 0.5))
    steps_at_10hz(credit, 20)
    result = credit.assign(101.25)  # judged moment in [100.75, 101.05]
    ids = [tid for tid, _ in result.assignments]
    weights = [w for _, w in result.assignments]
    assert ids == [7, 8, 9, 10]
    np.testing.assert_allclose(weights, [0.5 / 3, 1 / 3, 1 / 3, 0.5 / 3], atol=1e-9)
    assert sum(weights) == pytest.approx(1.0)


def test_window_credit_reasons_and_degenerate_window():
    credit = HumanCredit("window", delay_window_s=(0.2, 1.0), history_s=2.0)
    steps_at_10hz(credit, 10)  # 100.0 .. 101.0
    assert credit.assign(101.3).reason == "future"  # window ends at 101.1, not recorded yet
    assert credit.assign(101.15).credited
    assert credit.assign(100.1).reason == "too_old"  # window ends at 99.9
    # a window reaching before the history is renormalised over what is covered
    partial = credit.assign(100.45)  # [99.45, 100.25] -> steps 0..2
    assert [tid for tid, _ in partial.assignments] == [0, 1, 2]
    assert sum(w for _, w in partial.assignments) == pytest.approx(1.0)
    point = HumanCredit("window", delay_window_s=(0.3, 0.3))
    steps_at_10hz(point, 10)
    assert point.assign(100.75).assignments == ((4, 1.0),)


def test_credit_refuses_time_going_backwards_until_cleared():
    credit = HumanCredit("step")
    steps_at_10hz(credit, 3)
    with pytest.raises(ValueError, match="clear"):
        credit.record(3, 0.0, 0.1)
    with pytest.raises(ValueError, match="end_time"):
        credit.record(3, 200.0, 200.0)
    credit.clear()
    credit.record(3, 0.0, 0.1)
    assert credit.assign(0.05).assignments == ((3, 1.0),)


def test_credit_state_dict_round_trip():
    credit = HumanCredit("window", delay_window_s=(0.2, 0.5))
    steps_at_10hz(credit, 15)
    other = HumanCredit("window", delay_window_s=(0.2, 0.5))
    other.load_state_dict(credit.state_dict())
    assert other.assign(101.2) == credit.assign(101.2)


def test_apply_human_reward_patches_weighted_and_skips_overwritten():
    buffer = ReplayBuffer(capacity=4, state_dim=1, seed=0)
    credit = HumanCredit("window", delay_window_s=(0.0, 0.4))
    for k in range(6):  # ids 0..5, only 2..5 stay in the buffer
        tid = buffer.add([k], 0, 0.0, [k + 1], False)
        credit.record(tid, 0.1 * k, 0.1 * (k + 1))
    result = credit.assign(0.4)  # [0.0, 0.4] -> ids 0..3, a quarter each
    assert [tid for tid, _ in result.assignments] == [0, 1, 2, 3]
    assert apply_human_reward(buffer, result, 0.8) == 2
    np.testing.assert_allclose(buffer.human_rewards[[2, 3]], [0.2, 0.2], rtol=1e-6)
    assert buffer.human_rewards[[0, 1]].tolist() == [0.0, 0.0]


def test_a_step_over_which_the_vehicle_clock_stood_still_or_went_back_gets_no_credit():
    credit = HumanCredit("step")
    steps_at_10hz(credit, 5)  # transitions 0..4 over [100.0, 100.5)
    assert not credit.record_if_possible(5, 100.5, 100.5)  # no time passed: nothing to credit
    assert credit.assign(100.25).assignments == ((2, 1.0),)  # the history stands
    assert not credit.record_if_possible(6, 0.0, 0.1)  # back to 0 s: another clock, history cleared
    assert not credit.assign(100.25).credited
    assert credit.record_if_possible(7, 0.1, 0.2) and credit.assign(0.15).assignments == ((7, 1.0),)


def test_dqnhe_learns_from_env_plus_the_weighted_human_reward():
    buffer = ReplayBuffer(capacity=2, state_dim=1, seed=0)
    buffer.add([0.0], 0, 0.2, [1.0], False, human_reward=0.8)
    slots = np.array([0])
    assert buffer.rewards_of(slots, "both", human_weight=0.25)[0] == pytest.approx(0.4)
    assert buffer.rewards_of(slots, "both")[0] == pytest.approx(1.0)  # the paper's plain sum
    assert buffer.rewards_of(slots, "human", human_weight=0.25)[0] == pytest.approx(0.8)  # DQNH: the reward itself


# ---- n-step returns -------------------------------------------------------------------------


def chain(buffer: ReplayBuffer, rewards: list[float], start: float = 0.0, done_at: int | None = None) -> list[int]:
    """One episode of transitions s_k -> s_k+1 with these env rewards (state k: [start + k])."""
    return [buffer.add([start + k], 0, r, [start + k + 1], k == done_at) for k, r in enumerate(rewards)]


def row_of(buffer: ReplayBuffer, transition_id: int, **kwargs):
    """The sampled row of one transition (sampling with replacement hits every id of a few)."""
    batch = buffer.sample(256, "env", **kwargs)
    i = int(np.flatnonzero(batch.transition_ids == transition_id)[0])
    return batch.rewards[i], batch.next_states[i, 0], batch.dones[i], batch.bootstrap_discounts[i]


def test_n_step_rows_sum_the_next_rewards_discounted_and_bootstrap_n_steps_on():
    buffer = ReplayBuffer(capacity=16, state_dim=1, seed=0)
    chain(buffer, [1.0, 2.0, 4.0, 8.0, 0.0])
    reward, next_state, done, discount = row_of(buffer, 0, n_step=3, gamma=0.5)
    assert (reward, next_state, done, discount) == (1.0 + 0.5 * 2.0 + 0.25 * 4.0, 3.0, 0.0, 0.125)
    assert row_of(buffer, 0, n_step=1, gamma=0.5) == (1.0, 1.0, 0.0, 0.5)  # the one-step target


def test_n_step_rows_stop_at_a_termination_a_new_episode_and_the_newest_transition():
    buffer = ReplayBuffer(capacity=16, state_dim=1, seed=0)
    chain(buffer, [1.0, 2.0, 4.0], done_at=1)  # ids 0-2: terminated at id 1 (id 2 is not reached)
    chain(buffer, [1.0, 2.0], start=10.0)  # ids 3, 4: a new episode (its first state is not id 1's next)
    assert row_of(buffer, 0, n_step=3, gamma=0.5) == (2.0, 2.0, 1.0, 0.25)  # no bootstrap after the end
    assert row_of(buffer, 2, n_step=3, gamma=0.5) == (4.0, 3.0, 0.0, 0.5)  # cut by the new episode
    assert row_of(buffer, 4, n_step=3, gamma=0.5) == (2.0, 12.0, 0.0, 0.5)  # the newest: nothing follows


def test_n_step_rows_count_human_reward_credited_after_the_transition_was_stored():
    buffer = ReplayBuffer(capacity=16, state_dim=1, seed=0)
    ids = chain(buffer, [0.0, 0.0, 0.0])
    assert buffer.add_human_reward(ids[1], 0.8)
    batch = buffer.sample(256, "human", n_step=2, gamma=0.5)
    assert batch.rewards[batch.transition_ids == ids[0]][0] == pytest.approx(0.4)


def test_n_step_rows_across_the_ring_wrap_follow_ids_not_slots():
    buffer = ReplayBuffer(capacity=4, state_dim=1, seed=0)
    chain(buffer, [1.0, 1.0, 1.0, 1.0, 1.0, 2.0])  # ids 0..5; slots hold 2, 3, 4, 5
    assert row_of(buffer, 3, n_step=3, gamma=0.5) == (1.0 + 0.5 * 1.0 + 0.25 * 2.0, 6.0, 0.0, 0.125)


def test_a_restored_buffer_cuts_its_n_step_rows_where_the_original_does():
    buffer = ReplayBuffer(capacity=6, state_dim=1, seed=0)
    chain(buffer, [1.0, 2.0, 4.0])
    chain(buffer, [1.0, 2.0, 4.0, 8.0], start=10.0)  # a new episode, wrapping the ring: ids 1..6 stored
    restored = ReplayBuffer(capacity=6, state_dim=1, seed=1)
    restored.load_state_dict(buffer.state_dict())
    for transition_id in range(1, 7):
        assert row_of(restored, transition_id, n_step=3, gamma=0.5) == row_of(buffer, transition_id, n_step=3, gamma=0.5)
    assert row_of(restored, 2, n_step=3, gamma=0.5) == (4.0, 3.0, 0.0, 0.5)  # cut where the new episode starts
