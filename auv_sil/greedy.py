"""How a greedy flight turns a network's Q-values into a rudder angle: the greedy rule.

Every greedy flight (the learner's evaluations and policy selection, `learn --eval`, `auv-sil
fly`, the Lua script) flies its network through one of these rules:

    argmax            the action with the largest Q-value (numpy's argmax: the first of ties)
    hysteresis=M      the previous action again unless the greedy one beats it by more than M
                      of the Q spread (max - min over the actions): calms a near tie between
                      neighbouring rudder angles, which a plain argmax flips between at step rate
    blend=T           no discrete choice: the rudder is the mean of the actions' angles weighted
                      by softmax(Q / (T x the Q spread)); calms a policy that swings between two
                      angles (e.g. -5 and +5 deg, one and a half seconds each, about a path it
                      is on) where their Q-values cross, and is the argmax as T goes to 0
    lowpass=A         after either: the command moves A of the way from the previous command to
                      the chosen angle each step (a first-order low-pass filter, time constant
                      ~(1/A - 1) steps; 1: off), so a policy that alternates between neighbouring
                      angles to hold one between them commands about that one; with another
                      rule, written after it: 'hysteresis=0.15 lowpass=0.5'

Training's own steps are unchanged by the rule (epsilon-greedy over the discrete actions)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np


@dataclass(frozen=True)
class GreedyRule:
    hysteresis: float = 0.0
    """The margin of `sticky_choice`, a fraction of the Q spread in [0, 1)."""
    temperature: float = 0.0
    """The softmax temperature of `blended_rudder_rad`, a fraction of the Q spread in [0, 1]."""
    lowpass: float = 1.0
    """The weight of the newly chosen angle in the command, in (0, 1] (1: no filter)."""

    def __post_init__(self) -> None:
        if not 0 <= self.hysteresis < 1:
            raise ValueError(f"hysteresis must be in [0, 1), got {self.hysteresis}")
        if not 0 <= self.temperature <= 1:
            raise ValueError(f"blend temperature must be in [0, 1], got {self.temperature}")
        if self.hysteresis > 0 and self.temperature > 0:
            raise ValueError("a greedy rule is hysteresis or blend, not both")
        if not 0 < self.lowpass <= 1:
            raise ValueError(f"lowpass must be in (0, 1], got {self.lowpass}")

    @classmethod
    def parse(cls, text: str) -> "GreedyRule":
        """'argmax', 'hysteresis=M' or 'blend=T', optionally followed by ' lowpass=A' (as `str`
        writes them); ValueError otherwise."""
        tokens = str(text).split()
        values: dict[str, float] = {}
        for i, token in enumerate(tokens):
            name, _, value = token.partition("=")
            if token == "argmax" and i == 0:
                continue
            if name not in ("hysteresis", "blend", "lowpass") or not value or name in values \
                    or (name != "lowpass" and i != 0):
                raise ValueError(f"{text!r} is not a greedy rule (argmax, hysteresis=M or blend=T, "
                                 "then optionally lowpass=A)")
            try:
                values[name] = float(value)
            except ValueError:
                raise ValueError(f"{text!r}: {value!r} is not a number") from None
        if not tokens:
            raise ValueError("an empty greedy rule (argmax, hysteresis=M or blend=T, then optionally lowpass=A)")
        return cls(hysteresis=values.get("hysteresis", 0.0), temperature=values.get("blend", 0.0),
                   lowpass=values.get("lowpass", 1.0))

    def __str__(self) -> str:
        if self.temperature > 0:
            choice = f"blend={self.temperature:g}"
        else:
            choice = f"hysteresis={self.hysteresis:g}" if self.hysteresis > 0 else "argmax"
        return choice if self.lowpass == 1 else f"{choice} lowpass={self.lowpass:g}"

    def pilot(self, q_values: Callable[[Any], np.ndarray], actions_deg: tuple[float, ...]) -> Callable[[Any], float]:
        """state -> rudder rad for one flight (the hysteresis remembers the action chosen last)."""
        angles_rad = np.radians(np.asarray(actions_deg, dtype=float))
        previous: list[int | None] = [None]
        command: list[float | None] = [None]  # the previous command, for the low-pass

        def rudder(state: Any) -> float:
            q = q_values(state)
            if self.temperature > 0:
                chosen = blended_rudder_rad(q, angles_rad, self.temperature)
            else:
                previous[0] = sticky_choice(q, previous[0], self.hysteresis)
                chosen = float(angles_rad[previous[0]])
            if self.lowpass < 1 and command[0] is not None:
                chosen = command[0] + self.lowpass * (chosen - command[0])
            command[0] = chosen
            return chosen
        return rudder


def sticky_choice(q_values: np.ndarray, previous: int | None, margin: float) -> int:
    """The greedy action, unless the previous one is within `margin` of the Q spread of it: then
    the previous one again (hysteresis on the greedy choice). At 10 Hz one step's rudder barely
    changes the return, so neighbouring rudder angles have near-tied Q-values and a plain argmax
    flips between them; keeping the action until another is clearly better calms the rudder
    without retraining. margin 0 (or no previous action) is the plain argmax."""
    best = int(q_values.argmax())
    if previous is None or margin <= 0 or previous == best:
        return best
    spread = float(q_values[best] - q_values.min())
    return previous if float(q_values[best] - q_values[previous]) <= margin * spread else best


def blended_rudder_rad(q_values: np.ndarray, angles_rad: np.ndarray, temperature: float) -> float:
    """The actions' angles weighted by softmax(Q / (temperature x Q spread)); the greedy angle
    when the Q-values are all equal (no spread to scale by)."""
    q = np.asarray(q_values, dtype=float)
    spread = float(q.max() - q.min())
    if not spread > 0:
        return float(angles_rad[int(q.argmax())])
    weights = np.exp((q - q.max()) / (temperature * spread))
    return float(weights @ angles_rad / weights.sum())
