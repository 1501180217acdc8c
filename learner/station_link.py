"""The learner's side of the ground-station wire (auv_sil/feedback.py): human reward in, acks
and status out. Every human reward is appended to the feedback log before it is acknowledged.

The station may die and come back (another process, or another console): training never depends
on it. The station counts as gone once nothing came from it for `trainer.link_timeout_s` (it
heartbeats at 1 Hz), or when it was never heard; then a lockstep learner stops waiting for its
verdicts (`wait_verdict` returns at once, each step counted as a missed verdict) and trains on.
Hearing it again (a restarted station's first heartbeat, from a new address) brings it back: the
learner answers at that address, drops the dead one once it has been silent as long, and waits
for verdicts again. Both transitions are logged and counted (`station_losses`, `reconnects`).

The station may ask to pause (`paused`), save (`save_requested`) or stop (`stop_requested`); the
learner acts on them and says what it is doing with LRN_STATE (`set_state`), which the station
waits for before it shows "paused" or quits."""

from __future__ import annotations

import json
import logging
import math
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from auv_sil import feedback
from auv_sil import signing
from auv_sil.mav import companion_heartbeat, connect, mavlink, pack, pack_named_floats, read_messages
from auv_sil.signing import load_key
from auv_sil.sections.trainer import TrainerConfig

log = logging.getLogger("learner.station")


@dataclass
class HumanReward:
    stamp_ms: int
    """The vehicle time (time_boot_ms) the trainer was looking at."""
    value: float
    sender: tuple[int, int]


SEEN_KEPT = 10_000
"""Answered human rewards remembered for retries (at most one press per 0.1 s step: >= 1000 s)."""


class StationLink:
    """UDP endpoint the ground station talks to; collects human rewards and verdicts."""

    def __init__(self, cfg: TrainerConfig, endpoint: str, system_id: int, component_id: int,
                 feedback_log: Path):
        self.cfg = cfg
        self.conn = connect(endpoint, system_id, component_id)
        self.mav = self.conn.mav
        if cfg.signing_key_file:
            signing.sign(self.mav, load_key(cfg.signing_key_file, "trainer.signing_key_file"), link_id=2)
        self.log_file = open(feedback_log, "a", buffering=1)
        self.pending: list[HumanReward] = []
        self.verdict_times_ms: set[int] = set()  # steps the station has judged (lockstep sync)
        # (stamp_ms, value) -> ack value, so a retry gets the first answer and is credited once.
        # Bounded: retries come within seconds; SEEN_KEPT presses is minutes of training.
        self.seen: OrderedDict[tuple[int, float], int] = OrderedDict()
        self.paused = False
        self.save_requested = False
        self.stop_requested = False  # the station's LRN_STOP, or the learner's own Ctrl-C: stop waiting
        self.state = feedback.LEARNING  # what the learner says it is doing (LRN_STATE)
        self.refused = 0
        self.bad_frames = 0  # malformed datagrams at this endpoint
        self.last_heard: float | None = None
        self.station_losses = 0  # times the station went silent (lockstep stopped waiting for it)
        self.reconnects = 0  # times it was heard again after that
        self._gone = False
        self._next_heartbeat = 0.0
        if hasattr(self.conn, "clients_last_alive"):  # a udpin endpoint: forget a dead station's
            self.conn.timeout = cfg.link_timeout_s  # address once a live one is heard

    def send(self, msg: Any) -> None:
        self.conn.write(pack(self.mav, msg))

    def poll(self, timeout_s: float = 0.0) -> None:
        now = time.monotonic()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            self.send(companion_heartbeat())
            self._send_state()
        import select
        if timeout_s > 0:
            readable, _, _ = select.select([self.conn.fd], [], [], timeout_s)
            if not readable:
                return
        while True:
            msgs, bad, more = read_messages(self.conn)
            self.bad_frames += bad
            for msg in msgs:
                self._handle(msg)
            if not more:
                return

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        from_station = sender == (self.cfg.station_system_id, self.cfg.station_component_id)
        if from_station:
            self.last_heard = time.monotonic()
            if self._gone:
                self._gone = False
                self.reconnects += 1
                log.warning("ground station back: waiting for its verdicts again")
        if kind not in ("NAMED_VALUE_FLOAT", "NAMED_VALUE_INT"):
            return
        name = feedback.name_of(msg)
        if kind == "NAMED_VALUE_FLOAT" and name in (feedback.HUMAN_REWARD, feedback.HUMAN_NONE):
            if not from_station:
                self.refused += 1
                self.ack(msg.time_boot_ms, feedback.REFUSED_SENDER)
                return
            self.verdict_times_ms.add(msg.time_boot_ms)
            if name == feedback.HUMAN_NONE:
                return
            key = (msg.time_boot_ms, round(msg.value, 3))
            if key in self.seen:  # a retry: same answer, credited once
                self.ack(msg.time_boot_ms, self.seen[key])
                return
            if any((p.stamp_ms, p.value) == key for p in self.pending):
                return  # a retry of a press still waiting for its step: credit it once
            if not (math.isfinite(msg.value) and any(abs(msg.value - v) < 1e-3 for v in feedback.ALLOWED_REWARDS)):
                self.resolve(HumanReward(msg.time_boot_ms, round(msg.value, 4), sender), feedback.REFUSED_VALUE, [])
                return
            self.pending.append(HumanReward(msg.time_boot_ms, float(round(msg.value, 3)), sender))
        elif kind == "NAMED_VALUE_INT" and from_station:
            if name == feedback.PAUSE:
                self.paused = bool(msg.value)
            elif name == feedback.SAVE:
                self.save_requested = True
            elif name == feedback.STOP and msg.value:
                if not self.stop_requested:
                    log.warning("the ground station asked to stop training")
                self.stop_requested = True

    def set_state(self, state: int) -> None:
        """Say what the learner does now (LRN_STATE): at once when it changes, then at 1 Hz."""
        if state != self.state:
            self.state = state
            self._send_state()

    def _send_state(self) -> None:
        self.send(mavlink.MAVLink_named_value_int_message(0, feedback.STATE.encode(), self.state))

    def resolve(self, reward: HumanReward, result: int, credited: list[tuple[int, float]],
                step: int | None = None, episode: int | None = None) -> None:
        """Log (first) then acknowledge one human reward."""
        record = {"wall_time": time.time(), "stamp_ms": reward.stamp_ms, "value": reward.value,
                  "sender": list(reward.sender), "result": result,
                  "reason": feedback.REFUSAL_CODES.get(result, "credited"),
                  "credited": [[tid, round(w, 6)] for tid, w in credited],
                  "episode": episode, "step": step}
        self.log_file.write(json.dumps(record) + "\n")
        self.log_file.flush()
        if result < 0:
            self.refused += 1
        self.seen[(reward.stamp_ms, reward.value)] = result
        while len(self.seen) > SEEN_KEPT:
            self.seen.popitem(last=False)
        self.ack(reward.stamp_ms, result)

    def ack(self, stamp_ms: int, result: int) -> None:
        self.send(mavlink.MAVLink_named_value_int_message(stamp_ms, feedback.ACK.encode(), int(result)))

    def status(self, stamp_ms: int, values: dict[str, float]) -> None:
        """Publish a step's status stamped with its vehicle time (time_boot_ms), all its
        NAMED_VALUE_FLOATs in one datagram: one sendto and one wake-up of the station per step
        instead of ten (MAVLink parsers read a datagram as a byte stream of frames)."""
        self.conn.write(pack_named_floats(self.mav, stamp_ms, values))

    def wait_heard(self, timeout_s: float) -> bool:
        """Wait until the station has said something (a udpin endpoint cannot send before)."""
        deadline = time.monotonic() + timeout_s
        while self.last_heard is None and time.monotonic() < deadline and not self.stop_requested:
            self.poll(0.1)
        return self.last_heard is not None

    def station_alive(self, now: float | None = None) -> bool:
        """Heard from the station within trainer.link_timeout_s."""
        if self.last_heard is None:
            return False
        return (time.monotonic() if now is None else now) - self.last_heard <= self.cfg.link_timeout_s

    def wait_verdict(self, stamp: int, timeout_s: float) -> bool:
        """Lockstep sync: wait until the station judged the step stamped `stamp` (ms).

        False when no verdict came within timeout_s, or at once while the station is gone (see
        the module docstring): a dead station costs the learner at most link_timeout_s."""
        deadline = time.monotonic() + timeout_s
        while stamp not in self.verdict_times_ms:
            if self.stop_requested:
                return False
            now = time.monotonic()
            if not self.station_alive(now):
                self.poll(0.0)  # what arrived while the learner itself was busy is not silence
                if self.station_alive():
                    continue
                if not self._gone and self.last_heard is not None:
                    self._gone = True
                    self.station_losses += 1
                    log.warning("ground station silent for %.1f s: training on without its verdicts",
                                now - self.last_heard)
                return False
            remaining = deadline - now
            if remaining <= 0:
                return False
            self.poll(min(remaining, 0.05))
        self.verdict_times_ms.discard(stamp)
        if len(self.verdict_times_ms) > 4096:  # late verdicts of steps that stopped waiting
            self.verdict_times_ms.clear()
        return True

    def close(self) -> None:
        self.log_file.close()
        try:
            self.conn.close()
        except OSError:
            pass
