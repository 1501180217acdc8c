"""The simulated trainer: a parameterised oracle that judges each learner step like a human would.

Pure (no I/O, no wall clock): `SimulatedTrainer.answer(status)` takes one step's `Status` and
returns the `Verdict` the station sends for that step, stamped with that step's vehicle time:
a HUMAN_RWD value or None (HUMAN_NONE, "I judged this step and say nothing"). Every step gets
exactly one answer, so a lockstep learner waiting for it never stalls, and the answers depend
only on the seed and the sequence of statuses.

Per step, in this order (parameters: `auv_sil.sections.trainer.TrainerConfig`):

1. Budget: after `budget_episodes` episodes (counted from the first one seen) the trainer has
   tired and judges nothing more (it still answers: HUMAN_NONE).
2. Feedback? with probability `feedback_probability` (Advise's L) the trainer judges the step.
3. Verdict: the right-action test A (the rudder steers the course towards c_d: `oracle_rule`;
   with `steady_rudder` also: the rudder was not moved while the previous one would have passed)
   gives the sign, the closing test B (|d| shrank since the previous step, or |d| <= on_path_m)
   the strength: A and B +0.8, A only +0.5, B only -0.5, neither -0.8. It is the action that is
   judged; the motion only says how sure the trainer is. (Rudder positive = starboard, which
   turns the course clockwise, i.e. increases it: the right sign is that of wrap(c_d - c).)
4. Error: with probability `error_rate` the sign flips (SABL's eps; 1 - Advise's C).
5. Delay: the press lands `delay` vehicle seconds after the judged step (fixed | uniform |
   gamma, clipped to delay_max_s), on the step whose status is on display then, and is stamped
   with that step's time, as the human console stamps a key press. With the default zero delay
   the stamp is the judged step itself. A press never crosses an episode boundary (a human does
   not press about the previous run after a reset: it is dropped, counted), and at most one
   press lands per step (one key at a time: a second one due waits for the next step).

The random draws of step (episode, step) come from their own generator seeded by
(seed, episode, step), always three in the same order, so changing one parameter (say the error
rate) does not reshuffle which steps get feedback, and a status lost on the wire does not shift
the verdicts of later steps. A repeated status (the learner re-published a step) gets the same
answer again.
"""

from __future__ import annotations

import heapq
import math
import random
from collections import Counter, OrderedDict
from dataclasses import asdict, dataclass, field
from typing import Any

from auv_sil.sections.trainer import TrainerConfig
from ground_station.status import Status

STRONG, MILD = 0.8, 0.5


@dataclass(frozen=True)
class Judgement:
    """The trainer's opinion of one step, before the press lands."""

    episode: int
    step: int
    stamp_ms: int  # the judged step's vehicle time
    right_action: bool  # test A
    closing: bool  # test B
    correct_reward: float  # what a flawless trainer would give
    reward: float  # what this trainer gives (the sign flipped on an error)
    delay_s: float

    @property
    def flipped(self) -> bool:
        return self.reward != self.correct_reward


@dataclass(frozen=True)
class Verdict:
    """The answer to one step: HUMAN_RWD `reward` (or HUMAN_NONE when None) stamped stamp_ms."""

    stamp_ms: int
    reward: float | None
    press: Judgement | None = None  # the judgement this press carries (maybe of an earlier step)
    repeat: bool = False  # the same step was answered before (this is the same answer)


@dataclass
class OracleStats:
    steps: int = 0  # distinct steps answered
    repeats: int = 0  # re-published steps answered again
    judged: int = 0  # steps the trainer gave feedback on
    presses: int = 0  # presses sent (= judged - dropped - still queued)
    flipped: int = 0  # presses with the wrong sign
    dropped_at_reset: int = 0  # presses still in the trainer's head when the episode ended
    deferred: int = 0  # times a due press waited a step because another landed first
    tired_steps: int = 0  # steps after the budget ran out
    unjudgeable: int = 0  # steps missing the fields a verdict needs
    by_value: Counter = field(default_factory=Counter)

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["by_value"] = {f"{k:+.1f}": v for k, v in sorted(self.by_value.items())}
        return out


def _sign(x: float) -> int:
    return (x > 0) - (x < 0)


class SimulatedTrainer:
    """The oracle; see the module docstring. `answer` per step, `judge` for just the value."""

    def __init__(self, cfg: TrainerConfig | None = None):
        self.cfg = cfg or TrainerConfig()
        self.stats = OracleStats()
        self._first_episode: int | None = None
        self._episode: int | None = None
        self._prev_abs_d: float | None = None
        self._prev_rudder: float | None = None  # the previous step's rudder, rad (steady rule)
        self._last_stamp: int | None = None
        self._period_ms: int | None = None  # vehicle time between the last two steps
        self._queue: list[tuple[int, int, Judgement]] = []  # (due_ms, order, judgement) heap
        self._order = 0
        self._answers: OrderedDict[tuple[int, int | None, int | None], Verdict] = OrderedDict()
        self._rng = random.Random()

    # --- the public face ---

    def judge(self, status: Status) -> float | None:
        """The HUMAN_RWD value to send stamped with this status's time, or None (HUMAN_NONE)."""
        return self.answer(status).reward

    def answer(self, status: Status) -> Verdict:
        key = (status.time_boot_ms, status.episode, status.step)
        cached = self._answers.get(key)
        if cached is not None:
            self.stats.repeats += 1
            return Verdict(cached.stamp_ms, cached.reward, cached.press, repeat=True)
        if self._last_stamp is not None and status.time_boot_ms <= self._last_stamp:
            if status.episode == self._episode:
                # older than what was answered (reordered or stale): no judgement, no state change
                return Verdict(status.time_boot_ms, None)
            self._last_stamp = None  # the clock went back with a new episode: a new run
        verdict = self._answer_new(status)
        self._answers[key] = verdict
        while len(self._answers) > 64:
            self._answers.popitem(last=False)
        return verdict

    @property
    def tired(self) -> bool:
        """The budget of episodes is spent."""
        budget = self.cfg.budget_episodes
        return (budget > 0 and self._first_episode is not None and self._episode is not None
                and self._episode - self._first_episode >= budget)

    # --- one new step ---

    def _answer_new(self, status: Status) -> Verdict:
        self.stats.steps += 1
        stamp = status.time_boot_ms
        if status.episode != self._episode:
            self._new_episode(status.episode)
        elif self._last_stamp is not None:
            self._period_ms = stamp - self._last_stamp
        self._last_stamp = stamp
        self._judge(status)
        return self._land(stamp)

    def _new_episode(self, episode: int | None) -> None:
        self.stats.dropped_at_reset += len(self._queue)
        self._queue.clear()
        self._episode = episode
        if self._first_episode is None and episode is not None:
            self._first_episode = episode
        self._prev_abs_d = None
        self._prev_rudder = None
        self._period_ms = None

    def _judge(self, status: Status) -> None:
        error, rudder, d = status.heading_error, status.rudder, status.d
        if status.episode is None or status.step is None or error is None or rudder is None or d is None:
            self.stats.unjudgeable += 1
            return
        closing = abs(d) <= self.cfg.on_path_m or (self._prev_abs_d is not None and abs(d) < self._prev_abs_d)
        self._prev_abs_d = abs(d)
        prev_rudder, self._prev_rudder = self._prev_rudder, rudder
        if self.tired:
            self.stats.tired_steps += 1
            return
        rng = self._rng  # re-seeded: the same stream as random.Random(that string), unallocated
        rng.seed(f"auv-sil trainer {self.cfg.seed} {status.episode} {status.step}")
        speaks, errs, delay_u = rng.random(), rng.random(), rng.random()
        if speaks >= self.cfg.feedback_probability:
            return
        right = self.right_action(error, rudder, prev_rudder)
        correct = (STRONG if closing else MILD) if right else -(MILD if closing else STRONG)
        reward = -correct if errs < self.cfg.error_rate else correct
        delay = self.delay_s(delay_u, rng)
        judgement = Judgement(status.episode, status.step, status.time_boot_ms, right, closing,
                              correct, reward, delay)
        self.stats.judged += 1
        due = status.time_boot_ms + round(delay * 1000)
        heapq.heappush(self._queue, (due, self._order, judgement))
        self._order += 1

    def right_action(self, course_error: float, rudder: float, prev_rudder: float | None = None) -> bool:
        """Test A: does this rudder (rad, + = starboard) steer the course towards c_d? With
        steady_rudder, also: was it moved only when the previous rudder (rad; None on an
        episode's first step) would not have passed?"""
        cfg = self.cfg
        if cfg.steady_rudder and prev_rudder is not None:
            moved = abs(math.degrees(rudder - prev_rudder)) > cfg.steady_change_deg + 1e-9
            if moved and self._steers(course_error, prev_rudder):
                return False
        return self._steers(course_error, rudder)

    def _steers(self, course_error: float, rudder: float) -> bool:
        """oracle_rule's test of one rudder on its own."""
        cfg = self.cfg
        error_deg, rudder_deg = math.degrees(course_error), math.degrees(rudder)
        if cfg.oracle_rule == "reference":  # None (a TrainerConfig built by hand): direction
            limit = cfg.reference_limit_deg
            target = max(-limit, min(limit, cfg.reference_gain * error_deg))
            return abs(rudder_deg - target) <= cfg.reference_tolerance_deg + 1e-9
        if abs(error_deg) <= cfg.course_deadband_deg:
            return abs(rudder_deg) <= cfg.hold_rudder_deg + 1e-9
        return _sign(rudder_deg) == _sign(error_deg)

    def delay_s(self, u: float, rng: random.Random) -> float:
        """The reaction delay, vehicle s, from the step's uniform draw u (and rng for gamma)."""
        cfg = self.cfg
        if cfg.delay_model == "fixed":
            delay = cfg.delay_fixed_s
        elif cfg.delay_model == "uniform":
            low, high = cfg.delay_uniform_s
            delay = low + (high - low) * u
        else:
            shape, scale = cfg.delay_gamma
            delay = rng.gammavariate(shape, scale)
        return min(max(delay, 0.0), cfg.delay_max_s)

    def _land(self, stamp: int) -> Verdict:
        """The press on display at this step, if one is due (lands before the next step)."""
        if not self._queue or not self._lands(self._queue[0][0], stamp):
            return Verdict(stamp, None)
        _, _, judgement = heapq.heappop(self._queue)
        if self._queue and self._lands(self._queue[0][0], stamp):
            self.stats.deferred += 1
        self.stats.presses += 1
        self.stats.flipped += judgement.flipped
        self.stats.by_value[judgement.reward] += 1
        return Verdict(stamp, judgement.reward, judgement)

    def _lands(self, due_ms: int, stamp: int) -> bool:
        """Is a press due at due_ms made while this step is on display (before the next one)?
        The next step's time is estimated from the last period; unknown (an episode's first
        step): only a press due by now."""
        return due_ms < stamp + self._period_ms if self._period_ms else due_ms <= stamp
