"""Greedy rules (auv_sil/greedy.py): how a greedy flight turns Q-values into a rudder angle, and
how a policy file carries its rule."""

from __future__ import annotations

import io
import json
import math
import re

import numpy as np
import pytest

from auv_sil import policy_file
from auv_sil.greedy import GreedyRule, blended_rudder_rad, sticky_choice

ANGLES_DEG = (-5.0, 0.0, 5.0)


def rudder_deg(rule: GreedyRule, q_series: list[list[float]], angles_deg=ANGLES_DEG) -> list[float]:
    pilot = rule.pilot(lambda q: np.asarray(q, dtype=np.float32), angles_deg)
    return [round(math.degrees(pilot(q)), 9) for q in q_series]


def test_rules_read_and_write_as_text():
    for text, rule in (("argmax", GreedyRule()), ("hysteresis=0.25", GreedyRule(hysteresis=0.25)),
                       ("blend=0.2", GreedyRule(temperature=0.2)),
                       ("hysteresis=0.15 lowpass=0.5", GreedyRule(hysteresis=0.15, lowpass=0.5)),
                       ("argmax lowpass=0.3", GreedyRule(lowpass=0.3))):
        assert GreedyRule.parse(text) == rule and str(rule) == text
    for text, says in (("calm", "not a greedy rule"), ("blend=", "not a greedy rule"), ("blend=x", "not a number"),
                       ("hysteresis=1", "hysteresis must be in [0, 1)"), ("blend=1.5", "must be in [0, 1]"),
                       ("lowpass=0", "lowpass must be in (0, 1]"), ("lowpass=0.5 blend=0.1", "not a greedy rule"),
                       ("", "empty")):
        with pytest.raises(ValueError, match=re.escape(says)):
            GreedyRule.parse(text)
    with pytest.raises(ValueError, match="not both"):
        GreedyRule(hysteresis=0.1, temperature=0.1)


def test_a_blend_centres_a_policy_torn_between_two_angles_that_argmax_swings_between():
    # -5 and +5 deg nearly tied, 0 deg worse: the swing about a path that blending calms
    series = [[1.0, 0.0, 0.99], [0.99, 0.0, 1.0], [1.0, 0.0, 0.99]]
    assert rudder_deg(GreedyRule(), series) == [-5.0, 5.0, -5.0]
    blended = rudder_deg(GreedyRule(temperature=0.2), series)
    assert all(abs(r) < 0.25 for r in blended) and blended[0] == -blended[1]


def test_a_blend_weights_the_angles_by_the_softmax_of_q_over_the_temperature_times_the_spread():
    # q = (0, 1) over (0, 10) deg, T = 1: weights e^-1 and 1 -> 10 / (1 + e^-1) deg
    assert rudder_deg(GreedyRule(temperature=1.0), [[0.0, 1.0]], (0.0, 10.0)) == [round(10 / (1 + math.exp(-1)), 9)]
    # a cold blend is the argmax; equal Q-values have no spread: the first action's angle
    assert rudder_deg(GreedyRule(temperature=0.01), [[0.0, 1.0, 0.5]]) == [0.0]
    assert blended_rudder_rad(np.zeros(3), np.radians(ANGLES_DEG), 0.5) == math.radians(-5.0)


def test_a_lowpass_moves_the_command_that_fraction_of_the_way_to_the_angle_chosen_each_step():
    # argmax: -5, +5, +5, +5 deg; low-passed by half: -5, 0, 2.5, 3.75 (the first step unfiltered)
    series = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]
    assert rudder_deg(GreedyRule(lowpass=0.5), series) == [-5.0, 0.0, 2.5, 3.75]
    # a policy alternating between 0 and +5 deg to hold 2.5 commands about 2.5
    held = rudder_deg(GreedyRule(lowpass=0.5), [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]] * 10)[-4:]
    assert all(1.6 <= r <= 3.4 for r in held), held


def test_hysteresis_keeps_the_previous_action_until_another_beats_it_by_the_margin():
    series = [[0.0, 1.0, 0.0], [0.0, 0.9, 1.0], [0.0, 0.5, 1.0]]  # spread 1: +5 leads by 0.1, then 0.5
    assert rudder_deg(GreedyRule(hysteresis=0.2), series) == [0.0, 0.0, 5.0]
    assert rudder_deg(GreedyRule(), series) == [0.0, 5.0, 5.0]
    assert sticky_choice(np.array([0.0, 0.9, 1.0]), None, 0.2) == 2  # nothing chosen before: argmax


def small_policy(rule: GreedyRule) -> policy_file.Policy:
    rng = np.random.default_rng(0)
    params = [(rng.normal(size=(2, 3)).astype(np.float32), np.zeros(3, np.float32))]
    return policy_file.Policy(params, None, ANGLES_DEG, "line", False, ("d", "c"), "path: {}\n", {}, rule)


def test_a_policy_file_carries_its_greedy_rule_and_a_version_1_file_reads_as_its_margin(tmp_path):
    path = tmp_path / "p.npz"
    policy_file.write(path, small_policy(GreedyRule(temperature=0.15)))
    assert policy_file.read(path).greedy_rule == GreedyRule(temperature=0.15)

    arrays = dict(np.load(path))
    meta = json.loads(arrays["meta"].tobytes())
    del meta["greedy_rule"]
    meta.update(version=1, greedy_hysteresis=0.25)  # as files exported before greedy rules
    buffer = io.BytesIO()
    np.savez(buffer, **{**arrays, "meta": np.frombuffer(json.dumps(meta).encode(), np.uint8)})
    (tmp_path / "v1.npz").write_bytes(buffer.getvalue())
    assert policy_file.read(tmp_path / "v1.npz").greedy_rule == GreedyRule(hysteresis=0.25)

    meta.update(version=2, greedy_rule="blend=3")
    del meta["greedy_hysteresis"]
    buffer = io.BytesIO()
    np.savez(buffer, **{**arrays, "meta": np.frombuffer(json.dumps(meta).encode(), np.uint8)})
    (tmp_path / "bad.npz").write_bytes(buffer.getvalue())
    with pytest.raises(policy_file.PolicyFileError, match="greedy_rule: blend temperature must be in "):
        policy_file.read(tmp_path / "bad.npz")
