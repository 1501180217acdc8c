"""The ground station: the oracle (pure), the simulated trainer process and the curses console.

The tests play the learner with a plain pymavlink udpin socket: the station sends to it with
udpout, exactly as it sends to the real learner's trainer.learner_endpoint.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest

from auv_sil import feedback
from auv_sil.config import load_config
from auv_sil.sections.trainer import TrainerConfig
from conftest import Proc, client, free_udp_port, wait_for
from ground_station.oracle import SimulatedTrainer
from ground_station.status import Status, StatusAssembler

STATION_IDS = (255, 190)


def status(stamp_ms: int, episode: int = 1, step: int = 1, d: float = 5.0, error_deg: float = 10.0,
           rudder_deg: float = 10.0, course_deg: float = 90.0) -> Status:
    course = math.radians(course_deg)
    return Status(stamp_ms, episode, step, 0.3, d, course, course + math.radians(error_deg),
                  math.radians(error_deg), math.radians(rudder_deg), -0.1, 0.01,
                  tid=1000 + step, path_course=math.radians(90.0), lookahead_m=10.0)


def random_statuses(n: int, seed: int = 1, steps_per_episode: int = 100) -> list[Status]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        out.append(status(1000 + 100 * i, episode=1 + i // steps_per_episode,
                          step=1 + i % steps_per_episode, d=float(rng.normal(0, 5)),
                          error_deg=float(rng.normal(0, 20)),
                          rudder_deg=float(rng.choice([-20, -10, -5, 0, 5, 10, 20]))))
    return out


def exact(**kw) -> TrainerConfig:
    return TrainerConfig(feedback_probability=1.0, error_rate=0.0, **kw)


# --- (a) the oracle ---------------------------------------------------------------------------

def test_oracle_strengths_follow_the_action_and_the_motion():
    oracle = SimulatedTrainer(exact())
    # right rudder, not closing yet (first step, off the path): mild good
    assert oracle.judge(status(1000, step=1, d=5.0, error_deg=10, rudder_deg=10)) == 0.5
    assert oracle.judge(status(1100, step=2, d=4.0, error_deg=10, rudder_deg=5)) == 0.8  # right, closing
    assert oracle.judge(status(1200, step=3, d=4.5, error_deg=10, rudder_deg=-10)) == -0.8  # wrong, opening
    assert oracle.judge(status(1300, step=4, d=4.0, error_deg=-10, rudder_deg=10)) == -0.5  # wrong, closing
    assert oracle.judge(status(1400, step=5, d=0.5, error_deg=1, rudder_deg=0)) == 0.8  # on course: hold
    assert oracle.judge(status(1500, step=6, d=0.5, error_deg=1, rudder_deg=20)) == -0.5  # on course, hard over
    assert oracle.judge(status(1600, step=7, d=0.5, error_deg=20, rudder_deg=0)) == -0.5  # needs a turn, holds


def test_oracle_reference_rule_prefers_the_los_p_rudder():
    oracle = SimulatedTrainer(exact(oracle_rule="reference"))
    right = oracle.right_action
    r = math.radians
    assert right(r(10), r(10)) and right(r(10), r(5)) and not right(r(10), r(20))
    assert right(r(30), r(20)) and not right(r(30), r(10))  # saturates at reference_limit_deg
    assert right(r(2), r(0)) and not right(r(2), r(-5))


def test_oracle_steady_rudder_calls_a_needless_rudder_move_wrong():
    oracle = SimulatedTrainer(exact(steady_rudder=True))
    # every step judged, in order: the trainer remembers the previous step's rudder
    assert oracle.judge(status(1000, step=1, d=5.0, error_deg=10, rudder_deg=10)) == 0.5  # first step: direction
    assert oracle.judge(status(1100, step=2, d=4.0, error_deg=10, rudder_deg=5)) == -0.5  # 10 still steered: moved for nothing
    assert oracle.judge(status(1200, step=3, d=3.0, error_deg=10, rudder_deg=5)) == 0.8  # held, right way
    assert oracle.judge(status(1300, step=4, d=2.5, error_deg=-10, rudder_deg=-5)) == 0.8  # 5 now wrong: a move is right
    assert oracle.judge(status(1400, step=5, d=0.5, error_deg=1, rudder_deg=5)) == -0.5  # on course: -5 was a hold
    assert oracle.judge(status(1500, step=6, d=0.5, error_deg=1, rudder_deg=5)) == 0.8  # and 5 is one too: held
    assert oracle.judge(status(1600, step=7, d=0.5, error_deg=20, rudder_deg=-5)) == -0.5  # a move, the wrong way
    assert oracle.judge(status(1700, step=1, episode=2, d=5.0, error_deg=10, rudder_deg=20)) == 0.5  # new episode: no memory
    right = oracle.right_action
    r = math.radians
    assert right(r(10), r(10), r(10.5))  # within steady_change_deg: a hold
    assert not right(r(10), r(20), r(10)) and right(r(10), r(20), r(-5))
    reference = SimulatedTrainer(exact(oracle_rule="reference", steady_rudder=True)).right_action
    assert not reference(r(9), r(10), r(5)) and reference(r(9), r(10), r(0))  # 5 was within 5 deg of 9
    assert reference(r(12), r(10), r(10)) and not reference(r(12), r(20), r(20))


def test_oracle_statistics_match_its_parameters():
    cfg = TrainerConfig(feedback_probability=0.3, error_rate=0.2, seed=5)
    oracle = SimulatedTrainer(cfg)
    statuses = random_statuses(20_000)
    verdicts = [oracle.answer(s) for s in statuses]
    assert [v.stamp_ms for v in verdicts] == [s.time_boot_ms for s in statuses]  # one answer each
    presses = [v.press for v in verdicts if v.reward is not None]
    rate = len(presses) / len(statuses)
    assert abs(rate - 0.3) < 0.02, rate
    flips = sum(p.flipped for p in presses) / len(presses)
    assert abs(flips - 0.2) < 0.025, flips
    assert {v.reward for v in verdicts if v.reward is not None} == set(feedback.ALLOWED_REWARDS)
    for p in presses:  # the strength table, independently
        expected = {(True, True): 0.8, (True, False): 0.5, (False, True): -0.5, (False, False): -0.8}
        assert p.correct_reward == expected[(p.right_action, p.closing)]
        assert p.reward == (-p.correct_reward if p.flipped else p.correct_reward)
    assert oracle.stats.presses == len(presses) and oracle.stats.steps == len(statuses)


def test_oracle_is_deterministic_and_keyed_per_step():
    statuses = random_statuses(3000)
    run = lambda seed, seq: [(v.stamp_ms, v.reward) for v in map(SimulatedTrainer(TrainerConfig(seed=seed)).answer, seq)]
    assert run(3, statuses) == run(3, statuses)
    assert run(3, statuses) != run(4, statuses)
    # a lost status changes nothing about the other steps' draws (whether they get feedback)
    full = {stamp: reward is not None for stamp, reward in run(3, statuses)}
    gappy = {stamp: reward is not None for stamp, reward in run(3, statuses[:1500] + statuses[1501:])}
    assert all(full[stamp] == given for stamp, given in gappy.items())
    # changing the error rate leaves the feedback steps where they were
    other = SimulatedTrainer(TrainerConfig(seed=3, error_rate=0.4))
    assert {v.stamp_ms for v in map(other.answer, statuses) if v.reward is not None} == \
        {stamp for stamp, given in full.items() if given}


@pytest.mark.parametrize("model, mean", [("fixed", 0.3), ("uniform", 0.4), ("gamma", 0.56)])
def test_oracle_delay_lands_presses_later_stamped_with_the_step_on_display(model, mean):
    cfg = TrainerConfig(feedback_probability=0.2, error_rate=0.0, delay_model=model, delay_fixed_s=0.3,
                        delay_uniform_s=(0.2, 0.6), seed=1)
    oracle = SimulatedTrainer(cfg)
    statuses = random_statuses(6000, steps_per_episode=1000)
    verdicts = [oracle.answer(s) for s in statuses]
    presses = [v for v in verdicts if v.reward is not None]
    delays = [p.press.delay_s for p in presses]
    assert abs(np.mean(delays) - mean) < 0.05
    late = 0
    for v in presses:
        due = v.press.stamp_ms + round(v.press.delay_s * 1000)
        assert v.stamp_ms + 100 > due  # never before the reaction time is over (steps are 100 ms)
        late += v.stamp_ms > due  # waited for another press landing first
    assert late <= oracle.stats.deferred
    if model == "fixed":
        assert all(v.stamp_ms == v.press.stamp_ms + 300 for v in presses)
    assert oracle.stats.dropped_at_reset > 0  # presses in the trainer's head at the 5 resets


def test_oracle_default_stamps_the_judged_step_and_respects_the_budget():
    oracle = SimulatedTrainer(TrainerConfig(feedback_probability=1.0, budget_episodes=2))
    verdicts = [oracle.answer(s) for s in random_statuses(500, steps_per_episode=100)]  # episodes 1..5
    for v in verdicts[:200]:
        assert v.reward is not None and v.press.stamp_ms == v.stamp_ms  # zero delay: the step itself
    assert all(v.reward is None for v in verdicts[200:])  # tired after 2 episodes: HUMAN_NONE only
    assert oracle.stats.tired_steps == 300


def test_oracle_drops_presses_at_an_episode_reset_and_repeats_answers():
    oracle = SimulatedTrainer(exact(delay_fixed_s=0.5))
    for i in range(1, 4):
        assert oracle.judge(status(1000 + 100 * i, step=i)) is None  # the first presses land at step 6
    assert oracle.judge(status(2000, episode=2, step=1)) is None
    assert oracle.stats.dropped_at_reset == 3
    first = oracle.answer(status(2100, episode=2, step=2))
    again = oracle.answer(status(2100, episode=2, step=2))
    assert again.repeat and again.reward == first.reward and oracle.stats.repeats == 1


def test_oracle_follows_a_restarted_run_whose_clock_starts_over():
    oracle = SimulatedTrainer(exact())
    assert oracle.judge(status(90_000, episode=7, step=50)) is not None
    assert oracle.judge(status(80_000, episode=7, step=40)) is None  # stale: same episode, older
    assert oracle.judge(status(100, episode=1, step=1)) is not None  # a new run: judged again


def test_status_assembler_waits_for_every_field_and_drops_stragglers():
    asm = StatusAssembler(grace_s=0.3)
    names = list(feedback.STATUS_FIELDS)
    out = []
    for i, name in enumerate(names):
        out += asm.add(500, name, float(i), now=0.0)
    assert len(out) == 1 and out[0].episode == 0 and out[0].step == 1 and out[0].loss == 9.0
    assert asm.add(700, "D", 1.0, now=0.1) == []
    assert [s.time_boot_ms for s in asm.expire(now=0.5)] == [700]  # incomplete, after the grace
    assert asm.add(700, "C", 1.0, now=0.6) == [] and asm.expire(now=1.0) == []  # a straggler
    assert asm.incomplete == 1 and asm.stragglers == 1


# --- (b) the simulated trainer process --------------------------------------------------------

def send_status(conn, s: Status) -> None:
    values = {"EPISODE": s.episode, "STEP": s.step, "EPSILON": s.epsilon, "D": s.d, "C": s.course,
              "C_D": s.desired_course, "CRS_ERR": s.course_error, "RUDDER": s.rudder,
              "REWARD": s.reward, "LOSS": s.loss, "TID": s.tid, "PATH_CRS": s.path_course,
              "LOS_M": s.lookahead_m}
    for name, value in values.items():
        conn.mav.named_value_float_send(s.time_boot_ms, name.encode(), float(value))


def send_state(conn, state: int) -> None:
    """What the learner says it does (LRN_STATE)."""
    conn.mav.named_value_int_send(0, feedback.STATE.encode(), state)


def station_heartbeat(conn, timeout: float = 20.0):
    hb = wait_for(conn, "HEARTBEAT", timeout)
    assert hb.type == 6 and (hb.get_srcSystem(), hb.get_srcComponent()) == STATION_IDS  # MAV_TYPE_GCS
    return hb


def play_lockstep_learner(tmp_path, seed: int, statuses: list[Status]) -> tuple[list, dict]:
    """Send each status, wait for its answer (ack presses: every 7th refused), like the learner."""
    port = free_udp_port()
    conn = client(port, 255, 191)
    proc = Proc(["station", "--trainer", "simulated", "--learner", f"udpout:127.0.0.1:{port}",
                 "--seed", str(seed), "--set", "trainer.feedback_probability=0.5",
                 "--set", "trainer.error_rate=0.1"], cwd=tmp_path)
    try:
        station_heartbeat(conn)
        answers: list[tuple[int, str, float]] = []
        for s in statuses:
            send_status(conn, s)
            msg = wait_for(conn, "NAMED_VALUE_FLOAT", 10.0, lambda m: m.time_boot_ms == s.time_boot_ms
                           and feedback.name_of(m) in (feedback.HUMAN_REWARD, feedback.HUMAN_NONE))
            assert (msg.get_srcSystem(), msg.get_srcComponent()) == STATION_IDS
            answers.append((msg.time_boot_ms, feedback.name_of(msg), round(msg.value, 3)))
            if feedback.name_of(msg) == feedback.HUMAN_REWARD:
                result = feedback.REFUSED_NO_STEP if s.step % 7 == 0 else 5000 + s.step
                conn.mav.named_value_int_send(msg.time_boot_ms, feedback.ACK.encode(), result)
        tail = []  # nothing more may come but heartbeats (and re-sends of the same answer)
        deadline = time.monotonic() + 0.8
        while time.monotonic() < deadline:
            m = conn.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=0.1)
            if m is not None:
                tail.append((m.time_boot_ms, feedback.name_of(m), round(m.value, 3)))
        assert set(tail) <= set(a for a in answers if a[1] == feedback.HUMAN_REWARD), tail
    finally:
        assert proc.stop() == 0, proc.stderr[-2000:]
        conn.close()
    return answers, proc.summary()


def test_simulated_trainer_answers_every_step_once_reproducibly(tmp_path):
    statuses = random_statuses(160, seed=9, steps_per_episode=80)
    first, summary = play_lockstep_learner(tmp_path, 7, statuses)
    assert [a[0] for a in first] == [s.time_boot_ms for s in statuses]  # each step, once, in order
    second, _ = play_lockstep_learner(tmp_path, 7, statuses)
    assert second == first
    # what crossed the wire is exactly the oracle's answer, with the rule the default preset gives it
    trainer = load_config(None, ["trainer.seed=7", "trainer.feedback_probability=0.5", "trainer.error_rate=0.1"]).trainer
    assert (trainer.oracle_rule, trainer.steady_rudder) == ("reference", True)
    oracle = SimulatedTrainer(trainer)
    expected = [(s.time_boot_ms, *((feedback.HUMAN_REWARD, r) if (r := oracle.judge(s)) is not None
                                   else (feedback.HUMAN_NONE, 0.0))) for s in statuses]
    assert first == expected
    rewards = [a for a in first if a[1] == feedback.HUMAN_REWARD]
    refused = sum(1 for a, s in zip(first, statuses) if a[1] == feedback.HUMAN_REWARD and s.step % 7 == 0)
    assert 40 < len(rewards) < 120
    assert summary["steps_answered"] == len(statuses)
    assert summary["presses_sent"] == summary["acked"] == len(rewards)
    assert summary["refused"] == refused and summary["credited"] == len(rewards) - refused
    assert summary["lost"] == 0 and summary["none_sent"] == len(statuses) - len(rewards)


def test_station_refuses_bad_input(tmp_path):
    result = subprocess.run([sys.executable, "-m", "ground_station", "--set", "trainer.kind=none"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "trainer.kind is none" in result.stderr
    result = subprocess.run([sys.executable, "-m", "ground_station", "--set", "trainer.error_rate=1.5"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "trainer.error_rate" in result.stderr


# --- (c) the console in a real terminal (tmux) ------------------------------------------------

class Tmux:
    """A private tmux server (its own socket) running one command in a 120x40 pane."""

    def __init__(self, command: str, cwd):
        self.socket = f"auvsil-test-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self._tmux("new-session", "-d", "-s", "t", "-x", "120", "-y", "40", "-c", str(cwd), command)

    def _tmux(self, *args: str) -> str:
        return subprocess.run(["tmux", "-L", self.socket, *args], check=True, capture_output=True,
                              text=True, timeout=10).stdout

    def keys(self, *keys: str) -> None:
        for key in keys:
            self._tmux("send-keys", "-t", "t", "-l", key)

    def screen(self) -> str:
        return self._tmux("capture-pane", "-p", "-J", "-t", "t")

    def wait(self, text: str, timeout: float = 10.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            shown = self.screen()
            if text in shown:
                return shown
            time.sleep(0.1)
        raise AssertionError(f"{text!r} not on screen within {timeout}s:\n{self.screen()}")

    def close(self) -> None:
        subprocess.run(["tmux", "-L", self.socket, "kill-server"], capture_output=True, timeout=10)


def next_named(conn, kind: str, name: str, timeout: float = 5.0):
    return wait_for(conn, kind, timeout, lambda m: feedback.name_of(m) == name)


def quiet(conn, seconds: float) -> list:
    """Everything but heartbeats that arrives in `seconds`."""
    got, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        m = conn.recv_match(blocking=True, timeout=0.1)
        if m is not None and m.get_type() != "HEARTBEAT":
            got.append(m)
    return got


@pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux not installed (apt-get install -y tmux)")
def test_console_keys_acks_retries_and_link_loss(tmp_path):
    port = free_udp_port()
    conn = client(port, 255, 191)
    cmd = (f"{sys.executable} -m auv_sil station --trainer human --learner udpout:127.0.0.1:{port} "
           "--set trainer.press_retry_s=0.4 --set trainer.press_max_tries=3 "
           "--set trainer.link_timeout_s=1.5; echo EXIT=$?; sleep 60")
    tmux = Tmux(cmd, tmp_path)
    try:
        station_heartbeat(conn)
        tmux.wait("link WAITING")
        send_state(conn, feedback.LEARNING)
        send_status(conn, status(12340, episode=2, step=7, d=1.5, error_deg=10, rudder_deg=5, course_deg=90))
        shown = tmux.wait("step     7")
        for text in ("episode    2", "vehicle time     12.34 s", "d   +1.50 m", "course error  +10.0 deg",
                     "rudder   +5.0 deg", "desired course  100.0 deg", "actual course   90.0 deg",
                     "env reward -0.100", "epsilon 0.300", "LEARNING    link UP", "g +0.8 good",
                     "right of the path by 1.5 m", "desired course 10 deg to starboard",
                     "rudder 5 deg to starboard: turning toward the desired course", "|------->P"):
            assert text in shown, f"{text!r} not on screen:\n{shown}"

        tmux.keys("g")  # +0.8, stamped with the vehicle time on screen
        msg = next_named(conn, "NAMED_VALUE_FLOAT", feedback.HUMAN_REWARD)
        assert (msg.time_boot_ms, round(msg.value, 3)) == (12340, 0.8)
        assert (msg.get_srcSystem(), msg.get_srcComponent()) == STATION_IDS
        conn.mav.named_value_int_send(12340, feedback.ACK.encode(), 1007 + 1)  # TID 1007 on screen, + 1
        shown = tmux.wait("+0.8 good         credited")
        assert "ep   2 step     8  +0.8 good         credited" in shown  # one step number: the credited one

        tmux.keys("x", "z", "1", "q", "G", " ")  # unknown keys: nothing is sent, nothing breaks
        assert quiet(conn, 1.0) == []

        tmux.keys("v")  # -0.5, not acked: re-sent, then refused
        first = next_named(conn, "NAMED_VALUE_FLOAT", feedback.HUMAN_REWARD)
        retry = next_named(conn, "NAMED_VALUE_FLOAT", feedback.HUMAN_REWARD)
        assert {(m.time_boot_ms, round(m.value, 3)) for m in (first, retry)} == {(12340, -0.5)}
        tmux.wait("try 2")
        conn.mav.named_value_int_send(12340, feedback.ACK.encode(), feedback.REFUSED_TOO_OLD)
        tmux.wait("refused: stamped time is older than the credit window")

        send_status(conn, status(12540, episode=2, step=9))
        tmux.wait("step     9")
        tmux.keys("b")  # -0.8 never acked: three tries, then lost
        sends = [next_named(conn, "NAMED_VALUE_FLOAT", feedback.HUMAN_REWARD) for _ in range(3)]
        assert {(m.time_boot_ms, round(m.value, 3)) for m in sends} == {(12540, -0.8)}
        tmux.wait("lost (no ack after 3 tries)")

        tmux.keys("p")
        assert next_named(conn, "NAMED_VALUE_INT", feedback.PAUSE).value == 1
        tmux.wait("PAUSE REQUESTED: waiting for the learner to confirm")
        assert next_named(conn, "NAMED_VALUE_INT", feedback.PAUSE).value == 1  # re-sent: not confirmed
        send_state(conn, feedback.PAUSED)
        tmux.wait("PAUSED (confirmed by the learner")
        tmux.keys("g")  # nothing is learned while paused: not sent
        tmux.wait("presses are not sent")
        tmux.keys("p")  # (re-sends of the pause may still be on their way: wait for the resume)
        wait_for(conn, "NAMED_VALUE_INT", 5.0, lambda m: feedback.name_of(m) == feedback.PAUSE and m.value == 0)
        tmux.wait("PAUSED: asked the learner to resume")
        send_state(conn, feedback.LEARNING)
        tmux.wait("LEARNING    link UP")
        tmux.keys("s")
        assert next_named(conn, "NAMED_VALUE_INT", feedback.SAVE).value == 1

        conn.close()  # the learner goes away
        tmux.wait("link DOWN", timeout=6)
        tmux.keys("f")  # still takes keys; the press ends up lost, shown as such
        tmux.wait("+0.5 rather good  lost", timeout=6)
        conn = client(port, 255, 191)  # it comes back on the same port
        station_heartbeat(conn)
        send_status(conn, status(20000, episode=3, step=1))
        tmux.wait("link UP", timeout=6)
        tmux.wait("episode    3")

        tmux.keys("Q")  # asks the learner to stop, and quits when it says it did
        assert next_named(conn, "NAMED_VALUE_INT", feedback.STOP).value == 1
        tmux.wait("STOPPING: asked the learner to stop")
        send_state(conn, feedback.STOPPED)
        shown = tmux.wait("EXIT=0")
        summary = json.loads(next(ln for ln in shown.splitlines() if ln.startswith("{")))
        assert summary["trainer"] == "human" and summary["credited"] == 1 and summary["refused"] == 1
        assert summary["lost"] == 2 and summary["presses_sent"] == 4 and summary["learner_state"] == "stopped"
        assert summary["reconnects"] >= 1 and summary["link"] == "up"  # (this fake learner does not
        # heartbeat, so its quiet spells count as downs too)
    finally:
        tmux.close()
        conn.close()
