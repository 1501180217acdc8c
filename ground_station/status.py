"""The learner's per-step status, reassembled from its NAMED_VALUE_FLOAT messages.

The learner publishes one NAMED_VALUE_FLOAT per field (auv_sil.feedback.STATUS_FIELDS), all
stamped with the step's vehicle time. `StatusAssembler` groups them by stamp and hands out a
`Status` once every field has arrived, or when a newer stamp starts, or after a short wall-clock
grace (a lost datagram must not hold a step back forever). Each stamp is handed out once.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

from auv_sil.feedback import STATUS_FIELDS

_KEYS = {"EPISODE": "episode", "STEP": "step", "EPSILON": "epsilon", "D": "d", "C": "course",
         "C_D": "desired_course", "CRS_ERR": "course_error", "RUDDER": "rudder", "REWARD": "reward",
         "LOSS": "loss", "TID": "tid", "PATH_CRS": "path_course", "LOS_M": "lookahead_m"}
_INTEGERS = ("episode", "step", "tid")


def wrap_angle(angle: float) -> float:
    """Wrap to (-pi, pi]."""
    wrapped = math.remainder(angle, 2 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


@dataclass(frozen=True)
class Status:
    """One learner step as the station saw it (angles in rad; None: not received)."""

    time_boot_ms: int
    episode: int | None = None
    step: int | None = None
    epsilon: float | None = None
    d: float | None = None
    course: float | None = None
    desired_course: float | None = None
    course_error: float | None = None
    rudder: float | None = None
    reward: float | None = None
    loss: float | None = None
    tid: int | None = None
    """The learner's transition id of this step (what HRWD_ACK counts in)."""
    path_course: float | None = None
    """Path tangent course at P."""
    lookahead_m: float | None = None
    """|PS|: the LOS point S lies this far ahead of P along the tangent."""

    @classmethod
    def from_fields(cls, time_boot_ms: int, fields: dict[str, float]) -> "Status":
        """Build from {status name: value}; unknown names are ignored, non-finite ones dropped."""
        values: dict[str, float | int] = {}
        for name, value in fields.items():
            key = _KEYS.get(name)
            if key is None or not math.isfinite(value):
                continue
            values[key] = int(round(value)) if key in _INTEGERS else float(value)
        return cls(int(time_boot_ms), **values)

    @property
    def time_s(self) -> float:
        return self.time_boot_ms / 1000.0

    @property
    def heading_error(self) -> float | None:
        """wrap(c_d - c): the CRS_ERR field, or computed from C_D and C."""
        if self.course_error is not None:
            return self.course_error
        if self.desired_course is not None and self.course is not None:
            return wrap_angle(self.desired_course - self.course)
        return None


class StatusAssembler:
    """Groups status fields by stamp; `add` / `expire` return completed `Status`es, oldest first.

    A stamp already handed out is handed out again only if all its fields arrive again (the
    learner re-published the step); stragglers of a step closed early are dropped (counted)."""

    def __init__(self, grace_s: float = 0.3, remember: int = 256):
        self.grace_s = grace_s
        self.remember = remember
        # stamp -> (wall time first seen, fields, is a repeat of a stamp handed out)
        self._open: OrderedDict[int, tuple[float, dict[str, float], bool]] = OrderedDict()
        self._done: OrderedDict[int, None] = OrderedDict()  # stamps already handed out
        self.incomplete = 0  # steps handed out with fields missing
        self.stragglers = 0  # partial repeats dropped

    def add(self, time_boot_ms: int, name: str, value: float, now: float) -> list[Status]:
        if name not in STATUS_FIELDS:
            return []
        ready = []
        entry = self._open.get(time_boot_ms)
        if len(self._open) > (entry is not None):  # another step is open (if only this one: no)
            for stamp in list(self._open):  # a newer step started: older ones are as complete as they get
                if stamp < time_boot_ms:
                    ready += self._close(stamp)  # (never this step's entry)
        if entry is None:
            entry = self._open[time_boot_ms] = (now, {}, time_boot_ms in self._done)
        entry[1][name] = value
        if len(entry[1]) == len(STATUS_FIELDS):
            ready += self._close(time_boot_ms)
        return ready

    def expire(self, now: float) -> list[Status]:
        """Hand out steps whose fields have stopped coming (after grace_s)."""
        ready = []
        for stamp, (first, _, _) in list(self._open.items()):
            if now - first >= self.grace_s:
                ready += self._close(stamp)
        return ready

    def _close(self, stamp: int) -> list[Status]:
        _, fields, repeat = self._open.pop(stamp)
        complete = len(fields) == len(STATUS_FIELDS)
        if repeat and not complete:
            self.stragglers += 1
            return []
        self.incomplete += not complete
        self._done[stamp] = None
        self._done.move_to_end(stamp)
        while len(self._done) > self.remember:
            self._done.popitem(last=False)
        return [Status.from_fields(stamp, fields)]
