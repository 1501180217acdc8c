"""The ground station's MAVLink side: the link to the learner, presses and their acks.

`Station` owns one pymavlink connection to the learner (by default udpout to the learner's
udpin, trainer.learner_endpoint). Call `poll()` often (every ~50 ms); it

* sends a GCS HEARTBEAT every second (which is also how a udpin learner learns our address);
* reads what the learner sends: status fields (reassembled into `Status` by `StatusAssembler`,
  returned from `poll`), HRWD_ACK acks, heartbeats;
* tracks the link: "waiting" (never heard), "up", "down" (silent > trainer.link_timeout_s);
  hearing the learner again brings it back up (a reconnect, counted);
* re-sends presses: a press is sent, and re-sent every trainer.press_retry_s until its ack
  arrives; after trainer.press_max_tries sends without one it is shown as lost. A "future"
  refusal (the learner has not recorded that step yet) is not final: the press is re-sent when
  the next status arrives. Nothing is dropped silently: every press ends credited, refused or
  lost, and stays in `history` with that result.

Pause and stop are requests: re-sent every trainer.press_retry_s until the learner's LRN_STATE
says it is done (`learner_state`), so a display shows "paused" only when the learner is.

The wire is auv_sil/feedback.py. A press is identified by (stamp, value), the ack only by the
stamp, so a second press on the same stamp waits until the first has its answer (`queued`).
"""

from __future__ import annotations

import logging
import select
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any, Callable

from auv_sil import feedback, signing
from auv_sil.mav import connect, mavlink, pack, read_messages
from auv_sil.sections.trainer import TrainerConfig
from auv_sil.signing import load_key
from ground_station.status import Status, StatusAssembler

log = logging.getLogger("ground_station")

HEARTBEAT_PERIOD_S = 1.0
LINK_WAITING, LINK_UP, LINK_DOWN = "waiting", "up", "down"

QUEUED, WAITING, CREDITED, REFUSED, LOST, UNSENT = "queued", "waiting", "credited", "refused", "lost", "unsent"
FINAL = (CREDITED, REFUSED, LOST, UNSENT)


def station_connection(learner_endpoint: str) -> str:
    """The station's side of the learner's endpoint: udpin:H:P -> udpout:H:P (0.0.0.0 ->
    127.0.0.1), udpout -> udpin, tcpin -> tcp, tcp -> tcpin; anything else (serial) as it is."""
    kind, sep, rest = learner_endpoint.partition(":")
    if not sep:
        return learner_endpoint
    if kind not in ("udpin", "udpout", "udp", "tcpin", "tcp"):
        return learner_endpoint
    host, _, port = rest.rpartition(":")
    if kind in ("udpin", "udp"):
        return f"udpout:{'127.0.0.1' if host in ('', '0.0.0.0') else host}:{port}"
    if kind == "udpout":
        return f"udpin:{host}:{port}"
    if kind == "tcpin":
        return f"tcp:{'127.0.0.1' if host in ('', '0.0.0.0') else host}:{port}"
    return f"tcpin:{host}:{port}"


@dataclass(eq=False)  # identity: two presses alike are still two presses
class Press:
    """One human reward on its way to the learner."""

    value: float
    stamp_ms: int | None  # the vehicle time the trainer was looking at (None: no status yet)
    created: float
    episode: int | None = None  # what was on display when it was pressed
    step: int | None = None
    tid: int | None = None  # the displayed step's transition id (status TID), to read the ack in steps
    state: str = QUEUED
    tries: int = 0
    last_sent: float | None = None
    result: int | None = None  # the ack's value: credited step (>= 0) or refusal code
    resend_on_status: bool = False  # refused as "future": try again once the learner moved on

    @property
    def final(self) -> bool:
        return self.state in FINAL

    @property
    def credited_step(self) -> int | None:
        """The episode step the learner credited: the ack counts transitions (over the run), the
        display steps within the episode; the status's TID relates the two."""
        if self.state != CREDITED or self.step is None or self.tid is None or self.tid < 0:
            return None
        return self.step + (self.result - self.tid)

    def describe(self) -> str:
        if self.state == CREDITED:
            return "credited" if self.credited_step is not None else f"credited to transition {self.result}"
        if self.state == REFUSED:
            return f"refused: {feedback.REFUSAL_CODES.get(self.result, f'code {self.result}')}"
        if self.state == LOST:
            return f"lost (no ack after {self.tries} tries)"
        if self.state == UNSENT:
            return "not sent: no vehicle time yet (no status from the learner)"
        if self.state == QUEUED:
            return "queued behind a press on the same step"
        return f"sent, waiting for ack (try {self.tries})"


@dataclass
class StationCounters:
    presses: int = 0  # HUMAN_RWD presses made (keys or oracle)
    sends: int = 0  # HUMAN_RWD datagrams sent, retries included
    retries: int = 0
    acked: int = 0  # presses with a final ack
    credited: int = 0
    refused: int = 0
    lost: int = 0
    unsent: int = 0
    duplicate_acks: int = 0  # acks matching no press in flight (a retry's second ack)
    none_sent: int = 0  # HUMAN_NONE answers
    refusals: Counter = field(default_factory=Counter)
    statuses: int = 0
    link_downs: int = 0
    reconnects: int = 0
    bad_frames: int = 0


class Station:
    """The link to the learner; see the module docstring."""

    def __init__(self, connection: str, cfg: TrainerConfig | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.cfg = cfg or TrainerConfig()
        self.connection = connection
        self.clock = clock
        self.ids = (self.cfg.station_system_id, self.cfg.station_component_id)
        self.conn = connect(connection, *self.ids)
        self.mav = self.conn.mav
        if self.cfg.signing_key_file:
            signing.sign(self.mav, load_key(self.cfg.signing_key_file, "trainer.signing_key_file"), link_id=3)
        self.assembler = StatusAssembler()
        self.latest: Status | None = None  # the newest status: what the trainer is looking at
        self.history: deque[Press] = deque(maxlen=self.cfg.press_history)
        self._active: list[Press] = []  # presses not final yet, oldest first (never truncated)
        self.count = StationCounters()
        self.learner_id: tuple[int, int] | None = None
        self.last_heard: float | None = None
        self.paused_requested = False
        self.stop_requested = False
        self.learner_state: int | None = None  # LRN_STATE: what the learner says it does
        self.recent: deque[Status] = deque(maxlen=100)  # the latest statuses, oldest first (trends)
        self._next_command = 0.0  # when to re-send an unconfirmed pause / stop
        self._was_up = False
        self._next_heartbeat = 0.0

    # --- the loop ---

    def poll(self, timeout_s: float = 0.0) -> list[Status]:
        """Heartbeat, read, retry; the statuses completed since the last call, oldest first."""
        now = self.clock()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + HEARTBEAT_PERIOD_S
            self._send(mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3))
        if timeout_s > 0:
            try:
                select.select([self.conn.fd], [], [], min(timeout_s, max(0.0, self._next_heartbeat - now)))
            except (OSError, ValueError):
                pass
        statuses: list[Status] = []
        for _ in range(1000):  # bounded: a flood must not starve the keyboard
            try:
                msgs, bad, more = read_messages(self.conn)
            except OSError as err:  # e.g. the learner's port went away: keep going, show link down
                log.debug("receive failed: %s", err)
                break
            self.count.bad_frames += bad
            now = self.clock()
            for msg in msgs:
                statuses += self._handle(msg, now)
            if not more:
                break
        now = self.clock()
        statuses += self.assembler.expire(now)
        for status in statuses:
            self._on_status(status)
        self._retry(now, new_status=bool(statuses))
        self._repeat_commands(now)
        self._update_link(now)
        return statuses

    def _handle(self, msg: Any, now: float) -> list[Status]:
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if sender == self.ids:
            return []  # our own echo (a shared bus)
        self.last_heard = now
        self.learner_id = sender
        kind = msg.get_type()
        if kind == "NAMED_VALUE_FLOAT":
            return self.assembler.add(int(msg.time_boot_ms), feedback.name_of(msg), float(msg.value), now)
        if kind == "NAMED_VALUE_INT" and feedback.name_of(msg) == feedback.ACK:
            self._on_ack(int(msg.time_boot_ms), int(msg.value), now)
        elif kind == "NAMED_VALUE_INT" and feedback.name_of(msg) == feedback.STATE:
            self.learner_state = int(msg.value)
        return []

    def _on_status(self, status: Status) -> None:
        self.count.statuses += 1
        latest = self.latest
        if latest is None or status.time_boot_ms >= latest.time_boot_ms or status.episode != latest.episode:
            self.latest = status  # newer, or the clock went back with a new episode (a new run)
            if self.recent and (status.episode != self.recent[-1].episode
                                or status.time_boot_ms < self.recent[-1].time_boot_ms):
                self.recent.clear()  # a new episode: trends start over
            self.recent.append(status)

    def _on_ack(self, stamp_ms: int, result: int, now: float) -> None:
        press = next((p for p in self._active if p.state == WAITING and p.stamp_ms == stamp_ms), None)
        if press is None:
            self.count.duplicate_acks += 1
            return
        press.result = result
        if result == feedback.REFUSED_FUTURE and press.tries < self.cfg.press_max_tries:
            press.resend_on_status = True  # not final: the step is not recorded yet
            return
        self._finish(press, CREDITED if result >= 0 else REFUSED)
        self.count.acked += 1
        if result >= 0:
            self.count.credited += 1
        else:
            self.count.refused += 1
            self.count.refusals[feedback.REFUSAL_CODES.get(result, f"code {result}")] += 1
        self._send_queued(now)

    def _retry(self, now: float, new_status: bool) -> None:
        for press in list(self._active):
            if press.state != WAITING:
                continue
            if press.resend_on_status and new_status and self.latest is not None \
                    and self.latest.time_boot_ms > (press.stamp_ms or 0):
                if press.tries < self.cfg.press_max_tries:
                    press.resend_on_status = False
                    self._transmit(press, now)
                    continue
            if now - (press.last_sent or now) < self.cfg.press_retry_s:
                continue
            if press.tries >= self.cfg.press_max_tries:
                if press.result == feedback.REFUSED_FUTURE:
                    self._finish(press, REFUSED)
                    self.count.acked += 1
                    self.count.refused += 1
                    self.count.refusals[feedback.REFUSAL_CODES[feedback.REFUSED_FUTURE]] += 1
                else:
                    self._finish(press, LOST)
                    self.count.lost += 1
                continue
            self._transmit(press, now)
        self._send_queued(now)

    def _update_link(self, now: float) -> None:
        up = self.link_state(now) == LINK_UP
        if up and not self._was_up and self.count.link_downs:
            self.count.reconnects += 1
            log.info("learner link back up")
        if self._was_up and not up:
            if self.learner_stopped:  # it said it ended training: its silence is not a lost link
                log.info("the learner stopped and went quiet")
            else:
                self.count.link_downs += 1
                log.warning("learner link down (silent %.1f s)", now - (self.last_heard or now))
        self._was_up = up

    # --- what the trainer does ---

    def press(self, value: float, stamp_ms: int | None = None) -> Press:
        """Send human reward `value` about vehicle time `stamp_ms` (default: the latest status)."""
        shown = self.latest
        if stamp_ms is None and shown is not None:
            stamp_ms = shown.time_boot_ms
        now = self.clock()
        press = Press(float(value), stamp_ms, now)
        if shown is not None and shown.time_boot_ms == stamp_ms:
            press.episode, press.step, press.tid = shown.episode, shown.step, shown.tid
        self.count.presses += 1
        self.history.append(press)
        if stamp_ms is None:
            self._finish(press, UNSENT)
            self.count.unsent += 1
            return press
        self._active.append(press)
        self._send_queued(now)
        return press

    def answer_again(self, value: float, stamp_ms: int) -> Press:
        """The learner asked about a step again: re-send that press (credited once), or make it."""
        for press in reversed(self.history):
            if press.stamp_ms == stamp_ms and press.value == float(value):
                if press.final:
                    self._send_reward(press.value, stamp_ms)
                    self.count.sends += 1
                elif press.state == WAITING:
                    self._transmit(press, self.clock())
                return press
        return self.press(value, stamp_ms)

    def send_none(self, stamp_ms: int) -> None:
        """HUMAN_NONE: judged the step at stamp_ms, no feedback (not acked, not retried)."""
        self.count.none_sent += 1
        self._send(mavlink.MAVLink_named_value_float_message(stamp_ms, feedback.HUMAN_NONE.encode(), 0.0))

    def set_paused(self, paused: bool) -> None:
        """Ask the learner to pause (True) or resume learning (re-sent until it confirms)."""
        self.paused_requested = paused
        self._send_command(feedback.PAUSE, int(paused))
        self._next_command = self.clock() + self.cfg.press_retry_s

    def request_stop(self) -> None:
        """Ask the learner to end training (re-sent until it says it stopped)."""
        self.stop_requested = True
        self._send_command(feedback.STOP, 1)
        self._next_command = self.clock() + self.cfg.press_retry_s

    @property
    def paused_confirmed(self) -> bool:
        return self.learner_state == feedback.PAUSED

    @property
    def learner_stopped(self) -> bool:
        return self.learner_state == feedback.STOPPED

    def _repeat_commands(self, now: float) -> None:
        if now < self._next_command or self.learner_state is None or self.learner_stopped:
            return  # (a learner that never said its state cannot confirm: the first send is all)
        self._next_command = now + self.cfg.press_retry_s
        if self.stop_requested:
            self._send_command(feedback.STOP, 1)
        elif self.paused_requested != self.paused_confirmed:
            self._send_command(feedback.PAUSE, int(self.paused_requested))

    def save_checkpoint(self) -> None:
        self._send_command(feedback.SAVE, 1)

    # --- state for displays and summaries ---

    def link_state(self, now: float | None = None) -> str:
        if self.last_heard is None:
            return LINK_WAITING
        now = self.clock() if now is None else now
        return LINK_UP if now - self.last_heard <= self.cfg.link_timeout_s else LINK_DOWN

    def silent_for(self, now: float | None = None) -> float | None:
        if self.last_heard is None:
            return None
        return (self.clock() if now is None else now) - self.last_heard

    @property
    def in_flight(self) -> list[Press]:
        return [p for p in self._active if not p.final]

    def summary(self) -> dict[str, Any]:
        c = self.count
        return {
            "presses_sent": c.presses - c.unsent, "acked": c.acked, "credited": c.credited,
            "refused": c.refused, "refusals": dict(c.refusals), "lost": c.lost,
            "unsent": c.unsent, "pending": len(self.in_flight), "retries": c.retries,
            "datagrams_sent": c.sends, "duplicate_acks": c.duplicate_acks, "none_sent": c.none_sent,
            "statuses": c.statuses, "link": self.link_state(), "link_downs": c.link_downs,
            "reconnects": c.reconnects, "bad_frames": c.bad_frames,
            "learner_state": feedback.STATE_NAMES.get(self.learner_state, "unknown"),
        }

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass

    # --- the wire ---

    def _send_queued(self, now: float) -> None:
        busy = {p.stamp_ms for p in self._active if p.state == WAITING}
        for press in self._active:
            if press.state == QUEUED and press.stamp_ms not in busy:
                press.state = WAITING
                busy.add(press.stamp_ms)
                self._transmit(press, now)

    def _transmit(self, press: Press, now: float) -> None:
        if press.tries:
            self.count.retries += 1
        press.tries += 1
        press.last_sent = now
        self.count.sends += 1
        self._send_reward(press.value, press.stamp_ms)

    def _send_reward(self, value: float, stamp_ms: int | None) -> None:
        self._send(mavlink.MAVLink_named_value_float_message(
            int(stamp_ms or 0), feedback.HUMAN_REWARD.encode(), float(value)))

    def _send_command(self, name: str, value: int) -> None:
        stamp = self.latest.time_boot_ms if self.latest is not None else 0
        self._send(mavlink.MAVLink_named_value_int_message(stamp, name.encode(), value))

    def _finish(self, press: Press, state: str) -> None:
        press.state = state
        press.resend_on_status = False
        if press in self._active:
            self._active.remove(press)

    def _send(self, msg: Any) -> None:
        try:
            self.conn.write(pack(self.mav, msg))
        except OSError as err:  # nobody listening, network down: the link state shows it
            log.debug("send failed: %s", err)
