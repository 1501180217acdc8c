"""Credit a late human reward to the transitions the trainer was judging.

The ground station stamps each human reward with the vehicle time t_h the trainer was looking
at; it reaches the learner some steps later. `HumanCredit` keeps a bounded history of which
transition's action was executing over which span of vehicle time, and maps a stamp to
`(transition_id, weight)` pairs whose weights sum to 1:

- step: the transition whose action was executing at t_h (the stamp already names the moment
  judged, as the simulated trainer's does), weight 1.
- window: a human presses some time after the behaviour (TAMER, Knox & Stone 2009: mean
  ~0.56 s; Deep TAMER, Warnell et al. 2018: Uniform[0.2, 4] s). With a uniform delay density
  over [min, max], the judged moment lies in [t_h - max, t_h - min]; each transition gets the
  share of that window its execution span covers (Deep TAMER's weight: the integral of the
  delay density over the step), renormalised over what the history covers.

A stamp it cannot credit comes back with a reason instead: "future" (the step executing then is
not recorded yet: retry after the next step), "too_old" (older than the history) or "no_step"
(the time falls between recorded steps, e.g. during an episode reset).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from learner.replay import ReplayBuffer

if TYPE_CHECKING:  # only a type here; importing sections before auv_sil.config is circular
    from auv_sil.sections.agent import AgentConfig

CreditMode = Literal["step", "window"]


@dataclass(frozen=True)
class Credit:
    """Where one human reward goes: (transition_id, weight) pairs, or why it goes nowhere."""

    assignments: tuple[tuple[int, float], ...] = ()
    reason: Literal["future", "too_old", "no_step"] | None = None

    @property
    def credited(self) -> bool:
        return self.reason is None


@dataclass(frozen=True)
class StepSpan:
    """The vehicle-time span [start_time, end_time) over which a transition's action ran."""

    transition_id: int
    start_time: float
    end_time: float


class HumanCredit:
    """A bounded history of step time spans, and the rule that credits a stamped reward."""

    def __init__(self, mode: CreditMode = "step", delay_window_s: tuple[float, float] = (0.2, 1.0),
                 history_s: float = 10.0):
        min_delay, max_delay = delay_window_s
        if mode not in ("step", "window"):
            raise ValueError(f"mode must be 'step' or 'window', got {mode!r}")
        if not 0 <= min_delay <= max_delay <= history_s:
            raise ValueError("need 0 <= min_delay <= max_delay <= history_s")
        self.mode, self.min_delay, self.max_delay, self.history_s = mode, min_delay, max_delay, history_s
        self.spans: deque[StepSpan] = deque()

    @classmethod
    def from_config(cls, cfg: AgentConfig) -> "HumanCredit":
        return cls(cfg.human_credit, cfg.human_delay_window_s, cfg.human_credit_history_s)

    def record(self, transition_id: int, start_time: float, end_time: float) -> None:
        """Note that `transition_id`'s action ran from start_time (its state's vehicle time) to
        end_time (its next state's). Times must not go backwards: `clear()` after a clock reset."""
        if not end_time > start_time:
            raise ValueError(f"end_time must be > start_time, got [{start_time}, {end_time})")
        if self.spans and start_time < self.spans[-1].end_time:
            raise ValueError(
                f"step at {start_time} s starts before the previous one ended "
                f"({self.spans[-1].end_time} s); call clear() after a vehicle clock reset"
            )
        self.spans.append(StepSpan(transition_id, start_time, end_time))
        while self.spans[0].end_time < end_time - self.history_s:
            self.spans.popleft()

    def record_if_possible(self, transition_id: int, start_time: float, end_time: float) -> bool:
        """`record`, unless the vehicle clock did not advance over the step or went back before
        the previous one ended (a clock reset, or telemetry from something else claiming to be
        the vehicle): then nothing is recorded, a clock that went back clears the history (what
        was recorded no longer matches the vehicle's times), and the result is False. Human
        rewards for such a step are refused as having no step, not credited somewhere wrong."""
        if self.spans and start_time < self.spans[-1].end_time:
            self.clear()
            return False
        if not end_time > start_time:
            if end_time < start_time:
                self.clear()
            return False
        self.record(transition_id, start_time, end_time)
        return True

    def clear(self) -> None:
        self.spans.clear()

    def assign(self, stamp_time: float) -> Credit:
        """Credit a human reward stamped with vehicle time `stamp_time` (t_h)."""
        if self.mode == "step":
            return self._assign_point(stamp_time)
        start, end = stamp_time - self.max_delay, stamp_time - self.min_delay
        if start == end:
            return self._assign_point(start)
        return self._assign_window(start, end)

    def _assign_point(self, t: float) -> Credit:
        if not self.spans or t >= self.spans[-1].end_time:
            return Credit(reason="future")
        if t < self.spans[0].start_time:
            return Credit(reason="too_old")
        for span in reversed(self.spans):  # recent stamps are the common case
            if span.start_time <= t < span.end_time:
                return Credit(((span.transition_id, 1.0),))
            if span.end_time <= t:
                break
        return Credit(reason="no_step")

    def _assign_window(self, start: float, end: float) -> Credit:
        if not self.spans or end > self.spans[-1].end_time:
            return Credit(reason="future")
        if end <= self.spans[0].start_time:
            return Credit(reason="too_old")
        overlaps = []
        for span in self.spans:
            overlap = min(span.end_time, end) - max(span.start_time, start)
            if overlap > 0:
                overlaps.append((span.transition_id, overlap))
        total = sum(overlap for _, overlap in overlaps)
        if total <= 0:
            return Credit(reason="no_step")
        return Credit(tuple((tid, overlap / total) for tid, overlap in overlaps))

    def state_dict(self) -> dict[str, Any]:
        return {"spans": [(s.transition_id, s.start_time, s.end_time) for s in self.spans]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.spans = deque(StepSpan(int(i), float(a), float(b)) for i, a, b in state["spans"])


def apply_human_reward(replay: ReplayBuffer, credit: Credit, value: float) -> int:
    """Add `value` x weight to each credited transition still in the buffer; how many were."""
    return sum(replay.add_human_reward(tid, value * weight) for tid, weight in credit.assignments)
